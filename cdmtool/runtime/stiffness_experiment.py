"""The dynamic stiffness experiment of Section 5.3 on the simulated closed loop (Fig. 11).

The arm bends upward from straight to a pose, holds it, and returns to straight (the paper's
"horizontal state"), three times: (1) unloaded, (2) with a load at the end and impedance
control off, (3) with the load and impedance control on. The load hangs from the start, before
the move, as in the paper, so the desired tensions of runs (2) and (3) are the unloaded arm's:
run (1)'s recorded tensions when its log is written, else the model's static map along the move
— never a tare with the load on, which would see no tension error at all.

Error 1 = trajectory 1 − trajectory 2 and error 2 = trajectory 1 − trajectory 3, vertical, over
time and at the final stationary state (:mod:`cdmtool.analysis.stiffness`), where
K = F/ΔD (Eq. 38) with F = m·g.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from pathlib import Path

import numpy as np

from cdmtool.analysis.stiffness import StiffnessResult, stiffness_experiment
from cdmtool.config import Config
from cdmtool.errors import InputError, ModelError
from cdmtool.io.jobs import move_request
from cdmtool import jit
from cdmtool.model.kinematics import check_joints
from cdmtool.model.parameters import GRAVITY_M_S2
from cdmtool.model.poses import pose_move
from cdmtool.params import check_nonnegative, check_number
from cdmtool.planning.methods import profile_by_method
from cdmtool.planning.profile import Profile
from cdmtool.runtime.simulate import END_POINT_EVERY, SimRun, simulate_run

#: the default pose the arm bends up to (degrees): the two pitch joints 2 and 6 by 4°
BEND_DEG = (0.0, 4.0, 0.0, 0.0, 0.0, 4.0, 0.0, 0.0)
#: how long the arm holds the bent pose before it returns (s)
HOLD_S = 0.5
#: rest before the move and after it (s). The final stationary state is found in the end
#: point's motion (:mod:`cdmtool.analysis.stiffness`), not assumed from the tension loop's
#: settling time (control.settling_time_s is that of a held arm, the slowest case)
SETTLE_S = 3.0
#: the three runs, in order
RUNS = ("unloaded", "loaded", "impedance")


def bend_and_return(config: Config, bend: object, hold_s: float = HOLD_S) -> Profile:
    """The 12 cables' profile that bends the arm from straight to ``bend`` (rad; the static
    map), holds it ``hold_s`` and takes it back: two convolution moves (Section 3) with the
    config's limits, the second the first's displacements reversed."""
    arm = config.arm
    q = check_joints(bend, arm)
    hold = check_nonnegative("hold", hold_s, "s")
    move = pose_move(arm, to_joints=q, from_joints=np.zeros_like(q))
    up = profile_by_method("convolution", move_request(config, move.displacements, {}))
    back = profile_by_method("convolution", move_request(config, -move.displacements, {}))
    n_hold = round(hold * up.rate_hz)
    top = up.position[-1]

    def joined(name: str, offset: np.ndarray) -> np.ndarray:
        a, b = getattr(up, name), getattr(back, name)
        held = np.repeat((top if name == "position" else np.zeros_like(top))[None], n_hold, 0)
        return np.concatenate([a, held, b[1:] + offset])

    zero = np.zeros_like(top)
    return dataclasses.replace(
        up, position=joined("position", top), velocity=joined("velocity", zero),
        acceleration=joined("acceleration", zero), jerk=joined("jerk", zero),
        displacement=np.zeros_like(top), continuous_duration=None,
        details={**up.details, "move": "bend and return",
                 "bend_deg": np.degrees(q).tolist(), "hold_s": hold})


@dataclasses.dataclass(frozen=True)
class StiffnessRuns:
    """The three runs of the experiment and their errors (Eq. 38)."""

    load_g: float
    gravity: float
    #: F = m·g (N)
    force_n: float
    bend_deg: np.ndarray
    profile: Profile
    #: unloaded, loaded, loaded with impedance control
    runs: tuple[SimRun, SimRun, SimRun]
    #: trajectory 1 − trajectory 2 and trajectory 1 − trajectory 3, at :attr:`error_time`
    error_1: StiffnessResult
    error_2: StiffnessResult

    @property
    def error_time(self) -> np.ndarray:
        """The times of the errors (s): the end points as the run logs hold them."""
        return self.runs[0].time[::END_POINT_EVERY]

    @property
    def paper_stiffness_n_m(self) -> tuple[float, float]:
        """K with the paper's convention, F = 1 N for 100 g (scaled with the load), N/m."""
        scale = (self.load_g / 100.0) / self.force_n
        return self.error_1.stiffness_n_m * scale, self.error_2.stiffness_n_m * scale


@jit.compiled_mode
def run_stiffness_experiment(config: Config, load_g: float = 100.0, bend: object = None,
                             gravity: float = GRAVITY_M_S2, seed: int = 0,
                             log_paths: tuple[Path, Path, Path] | None = None,
                             settle_s: float = SETTLE_S, hold_s: float = HOLD_S,
                             progress: Callable[[int, int], None] | None = None,
                             plant_config: Config | None = None) -> StiffnessRuns:
    """Runs (1), (2), (3) on the simulated arm from the straight pose; their logs in
    ``log_paths`` if given. ``progress(done, total)`` counts the ticks of all three runs.
    ``plant_config``: the arm the plant is, if not ``config``'s (a hidden truth)."""
    load = check_number("load", load_g, "g", minimum=0.0, exclusive=True)
    g = check_number("gravity", gravity, "m/s²", minimum=0.0, exclusive=True)
    q = np.radians(BEND_DEG) if bend is None else np.asarray(bend, dtype=float)
    profile = bend_and_return(config, q, hold_s)
    straight = np.zeros(q.shape)
    paths = log_paths or (None, None, None)
    total = 3 * (profile.n_samples + 2 * round(settle_s * profile.rate_hz))

    def counted(offset: int):
        if progress is None:
            return None
        return lambda done, _: progress(offset + done, total)

    per_run = total // 3
    first = simulate_run(profile, config, load_g=0.0, gravity=g, from_joints=straight,
                         desired_tension="model", seed=seed, settle_s=settle_s,
                         log_path=paths[0], progress=counted(0), plant_config=plant_config)
    desired: str | Path = "model" if paths[0] is None else Path(paths[0])
    loaded = [simulate_run(profile, config, load_g=load, gravity=g, impedance=impedance,
                           from_joints=straight, desired_tension=desired, seed=seed,
                           settle_s=settle_s, log_path=path,
                           progress=counted(per_run * (i + 1)), plant_config=plant_config)
              for i, (impedance, path) in enumerate(((False, paths[1]), (True, paths[2])))]
    runs = (first, *loaded)
    for i, (run, name) in enumerate(zip(runs, RUNS), start=1):
        if run.stop_reason != "done":
            raise ModelError(f"run {i} ({name}, {load if i > 1 else 0:g} g) stopped before "
                             f"its end: {run.stop_reason}")
    force = load * 1e-3 * g
    errors = []
    # on the end points as the logs hold them (every END_POINT_EVERY ticks), so that
    # `analyze stiffness` of the three logs gives these very numbers
    logged = slice(None, None, END_POINT_EVERY)   # StiffnessRuns.error_time
    for i, run in enumerate(loaded, start=2):
        try:
            errors.append(stiffness_experiment(first.time[logged], first.end_point[logged],
                                               run.end_point[logged], force))
        except InputError as e:  # the arm did not come to rest: a result of the model
            raise ModelError(f"run 1 ({RUNS[0]}) against run {i} ({RUNS[i - 1]}, {load:g} g): "
                             f"{e}") from None
    return StiffnessRuns(load, g, force, np.degrees(q), profile, runs, *errors)
