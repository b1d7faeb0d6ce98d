"""Calibration of the lab's own arm from what its runs measured (docs/calibration.md).

Only the measured signals of a run count — slider positions and velocities (rotor angle and
speed, Eqs. 35–36), cable tensions, and the currents the host sent — never what the host
assumed. Two fits, each :func:`scipy.optimize.least_squares` on the model:

* **Statics, at rest.** Wherever every slider stands still for a while (the tare, the holds
  before, between and after moves), the arm rests in the static equilibrium of those slider
  positions under its load (:func:`cdmtool.model.statics.static_equilibrium`). The tensions
  measured there are fitted with: the cables' rigidity EA (one for the arm, one per module or
  one per cable: the simplest grouping the rests cannot reject), each tension sensor's offset,
  and each run's load at the end point (from the tensions' moments: no one's word for it). A
  rise of tension with slider travel, ΔT ≈ EA/ℓ·ΔX corrected for the arm's motion by the
  model, is what tells EA; a run without slider moves at rest does not tell it.
* **Drives, in motion.** Each tick where a slider slides, the motor's equation of
  :mod:`cdmtool.model.kernels` (implicit in the viscous term, as there),
  J·(ω⁺ − ω)/h = K_t·i(n − d) − s_c·T·l_s/2π − b·ω⁺ − sign(ω⁺)·(τ_c + μ·r_s·T),
  is fitted for the viscous friction b, the Coulomb friction τ_c and the screw's thread
  friction μ (its load-dependent part), for each delay d of the command (ticks); the delay is
  the d of least residual. K_t, J and r_s stay at their priors: the frictions are relative to
  them.

Every value comes with a 95 % interval from the fit's Jacobian, (JᵀJ)⁻¹·s², and its fit's
residual. A parameter whose interval is wider than :data:`IDENTIFIABLE` says, or that lies in
a direction the data do not move (the runs did not excite it), is reported as unidentifiable
and left at its prior: an EA is then fixed there and the statics fitted again without it;
the sensors' offsets and the loads are always fitted (fixed at a wrong value they would bias
the rest), and an offset not identified is not written.

Pure: arrays in, dataclasses out; no I/O.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable

import numpy as np

from cdmtool.errors import InputError, ModelError
from cdmtool.model.drive import slider_to_motor_angle
from cdmtool.model.parameters import CABLES_PER_MODULE, GRAVITY_M_S2, N_CABLES, ArmParameters
from cdmtool.model.statics import static_equilibrium
from cdmtool.params import check_finite

#: a slider at rest moves slower than this (mm/s)
REST_SPEED_MM_S = 0.01
#: the shortest rest the statics use (s); only its settled tail counts (the links settle)
MIN_REST_S = 0.2
#: a rest's averaged tail is settled when no tension's mean differs between the tail's two
#: halves by more than this many of that difference's standard errors
SETTLED_SIGMAS = 3.0
#: a slider slides (for the drives' fit) faster than this (mm/s), at both ends of the tick
SLIDING_SPEED_MM_S = 0.05
#: the delays tried (ticks)
MAX_DELAY_TICKS = 5
#: the widest 95 % half-interval an identified parameter may have, in its fit's units: EA's
#: relative, an offset's N, a load's g, a friction's relative to its prior
IDENTIFIABLE = {"ea": 0.10, "offset": 2.0, "load": 20.0, "friction": 0.5}
#: groups of cables are told apart only if their EA differ by more than this (relative) as
#: well as beyond their intervals: smaller differences change no prediction that matters
TELL_APART = 0.02
#: the EA groupings, simplest first
EA_GROUPINGS = ("arm", "module", "cable")
#: 95 % of a normal distribution
Z95 = 1.959963984540054


@dataclasses.dataclass(frozen=True)
class RunSignals:
    """The measured signals of one run, one row per tick (arrays (n,) or (n, 12))."""

    name: str
    time: np.ndarray
    #: measured slider position X (mm) and velocity (mm/s)
    x: np.ndarray
    v: np.ndarray
    #: measured tension (N)
    tension: np.ndarray
    #: current sent to the C610 (A)
    current: np.ndarray

    def __post_init__(self) -> None:
        n = self.time.shape[0]
        for field in ("x", "v", "tension", "current"):
            a = getattr(self, field)
            if a.shape != (n, N_CABLES):
                raise InputError(f"run {self.name}: {field} must have shape ({n}, {N_CABLES}), "
                                 f"got {a.shape}")
            check_finite(a, lambda i, f=field: f"run {self.name}: {f} at tick {i[0]}, cable "
                         f"{i[1] + 1:02d}")
        if n < 3 or np.any(np.diff(self.time) <= 0):
            raise InputError(f"run {self.name}: needs at least 3 ticks in increasing time")


@dataclasses.dataclass(frozen=True)
class Rest:
    """A stretch of one run with every slider still: its settled tail, averaged."""

    run: int
    start_s: float
    end_s: float
    x: np.ndarray
    tension: np.ndarray
    #: the standard error of each tension's mean (N)
    tension_se: np.ndarray


@dataclasses.dataclass(frozen=True)
class Estimate:
    """One identified parameter (in the config's unit), or the prior where not identifiable."""

    #: the config key it belongs to (``arm.cable_rigidity``, ``sim.delay_ticks``, …), with
    #: ``[i]`` for an item of a list
    key: str
    unit: str
    value: float
    prior: float
    #: the 95 % interval (value ± half_width); inf where not identifiable
    half_width: float
    identified: bool
    #: the RMS residual of the fit it comes from, in that fit's unit
    residual: float
    residual_unit: str

    @property
    def interval(self) -> tuple[float, float]:
        return self.value - self.half_width, self.value + self.half_width


@dataclasses.dataclass(frozen=True)
class StaticsFit:
    grouping: str
    #: EA per cable (N), (12,)
    rigidity: np.ndarray
    offsets: np.ndarray
    loads_g: np.ndarray
    estimates: tuple[Estimate, ...]
    rests: tuple[Rest, ...]
    #: per rest: the tensions the fit's model and the prior's model give (N), (n_rest, 12)
    model_tension: np.ndarray
    prior_tension: np.ndarray
    rms_n: float
    #: the consistency test that chose the grouping: (grouping, χ², its 99 % bound) tried
    grouping_tests: tuple[tuple[str, float, float], ...]
    #: the still stretches left out because their tensions had not settled: (run, start s,
    #: end s, the largest drift of a tension's mean over the last half of the stretch, N)
    unsettled: tuple[tuple[int, float, float, float], ...] = ()


@dataclasses.dataclass(frozen=True)
class DriveFit:
    delay_ticks: int
    #: RMS residual (N·m) of the best fit for each delay tried
    delay_residuals: tuple[float, ...]
    estimates: tuple[Estimate, ...]
    rms_nm: float
    #: per sliding tick of the first run with any: time, cable, measured ω⁺ and the
    #: calibrated and the prior friction's one-tick prediction of it (rad/s)
    trace: tuple[np.ndarray, int, np.ndarray, np.ndarray, np.ndarray]
    n_ticks: int


@dataclasses.dataclass(frozen=True)
class Calibration:
    statics: StaticsFit | None
    drive: DriveFit | None
    #: why a fit could not run (no rest with moves, no sliding ticks)
    notes: tuple[str, ...]

    @property
    def estimates(self) -> tuple[Estimate, ...]:
        return (self.statics.estimates if self.statics else ()) + \
            (self.drive.estimates if self.drive else ())


def find_rests(runs: list[RunSignals], rest_speed: float = REST_SPEED_MM_S,
               min_rest_s: float = MIN_REST_S,
               unsettled: list[tuple[int, float, float, float]] | None = None) -> list[Rest]:
    """The stretches of each run where every slider is still for ``min_rest_s`` or longer,
    each averaged over its settled tail (:func:`settled_tail`: the links settle after the
    sliders stop, for about a second on the prototype). A stretch whose tensions are still
    drifting at its end is left out, and added to ``unsettled`` if given: averaged, it would
    bias the fit far beyond the interval the fit claims."""
    rests = []
    for r, run in enumerate(runs):
        still = np.all(np.abs(run.v) < rest_speed, axis=1)
        edges = np.flatnonzero(np.diff(np.concatenate([[0], still.astype(int), [0]])))
        for a, b in zip(edges[::2], edges[1::2]):
            if run.time[b - 1] - run.time[a] < min_rest_s:
                continue
            half = a + (b - a) // 2
            if np.ptp(run.x[half:b], axis=0).max() > 0.01:   # crept: not at rest
                continue
            start, drift = settled_tail(run.tension, half, b)
            if start is None:
                if unsettled is not None:
                    unsettled.append((r, float(run.time[a]), float(run.time[b - 1]), drift))
                continue
            t = run.tension[start:b]
            se = t.std(axis=0, ddof=1) / math.sqrt(b - start)
            rests.append(Rest(r, float(run.time[a]), float(run.time[b - 1]),
                              run.x[start:b].mean(axis=0), t.mean(axis=0), se))
    return rests


def settled_tail(tension: np.ndarray, start: int, end: int, shortest: int = 50
                 ) -> tuple[int | None, float]:
    """Where the settled tail of the rest ``tension[start:end]`` begins: the window from
    ``start`` to the end, halved from its front while the means of its two halves differ by
    more than :data:`SETTLED_SIGMAS` standard errors for some cable, down to ``shortest``
    samples (None: not settled). Also the largest difference of the two halves' means of the
    window from ``start`` (N), what an unsettled rest is reported with."""
    drift = None
    while end - start >= shortest:
        mid = start + (end - start) // 2
        first, second = tension[start:mid], tension[mid:end]
        gap = np.abs(second.mean(axis=0) - first.mean(axis=0))
        if drift is None:
            drift = float(gap.max())
        se = np.sqrt(first.var(axis=0, ddof=1) / len(first)
                     + second.var(axis=0, ddof=1) / len(second))
        if np.all(gap <= SETTLED_SIGMAS * np.maximum(se, 1e-12)):
            return start, drift
        start = mid
    return None, 0.0 if drift is None else drift


def _ea_groups(grouping: str) -> np.ndarray:
    """The EA parameter each cable uses, (12,) int."""
    if grouping == "arm":
        return np.zeros(N_CABLES, dtype=int)
    if grouping == "module":
        return np.arange(N_CABLES) // CABLES_PER_MODULE
    return np.arange(N_CABLES)


def _covariance(jac: np.ndarray, residual: np.ndarray, floor: float = 0.0
                ) -> tuple[np.ndarray, float, np.ndarray]:
    """(JᵀJ)⁻¹·s² with s the residual's RMS (at least ``floor``, the measurements' own
    noise: a fit with as many parameters as data has no residual to tell it), s, and which
    parameters take part in a direction the data do not excite (a singular value of J below
    1e-8 of the largest: there the interval is unbounded)."""
    m, p = jac.shape
    s2 = max(float(residual @ residual) / max(m - p, 1), floor ** 2)
    jtj = jac.T @ jac
    ridge = 1e-12 * max(float(np.trace(jtj)), 1e-300)
    cov = np.linalg.inv(jtj + ridge * np.eye(p)) * s2
    # the right singular vectors only (p × p: fewer rows than parameters are padded with
    # zeros, each a direction nothing excites); the left ones would be m × m, 29 GiB for the
    # 62,715 sliding ticks of one `sim stiffness`
    _, sv, vt = np.linalg.svd(np.vstack([jac, np.zeros((max(p - m, 0), p))]),
                              full_matrices=False)
    flat = vt[sv < 1e-8 * max(float(sv[0]) if sv.size else 0.0, 1e-300)]
    unexcited = np.any(np.abs(flat) > 1e-3, axis=0) if flat.size else np.zeros(p, dtype=bool)
    return cov, math.sqrt(s2), unexcited


class _Statics:
    """The rests' tensions as a function of [log EA factors | offsets (N) | loads (100 g)]."""

    def __init__(self, arm: ArmParameters, rests: list[Rest], n_runs: int, grouping: str,
                 gravity: float, checkpoint: Callable[[], None] = lambda: None):
        self.arm, self.rests, self.gravity = arm, rests, gravity
        self.checkpoint = checkpoint
        self.grouping, self.groups = grouping, _ea_groups(grouping)
        self.n_ea = int(self.groups.max()) + 1
        self.n_runs = n_runs
        self.ea0 = arm.cable_rigidity * np.asarray(arm.cable_rigidity_scale)
        self.q = [None] * len(rests)
        self.measured = np.concatenate([r.tension for r in rests])

    def split(self, p: np.ndarray):
        return (p[:self.n_ea], p[self.n_ea:self.n_ea + N_CABLES],
                100.0 * p[self.n_ea + N_CABLES:])

    def arm_of(self, log_factor: np.ndarray) -> ArmParameters:
        ea = self.ea0 * np.exp(log_factor[self.groups])
        base = float(np.exp(np.mean(np.log(ea))))
        return dataclasses.replace(self.arm, cable_rigidity=base,
                                   cable_rigidity_scale=tuple(float(e / base) for e in ea))

    def tensions(self, p: np.ndarray) -> np.ndarray:
        log_factor, offsets, loads = self.split(p)
        arm = self.arm_of(log_factor)
        out = []
        for i, rest in enumerate(self.rests):
            self.checkpoint()   # a fit evaluates this hundreds of times
            eq = static_equilibrium(arm, rest.x, max(float(loads[rest.run]), 0.0), self.gravity,
                                    q_start=self.q[i], strict=False)
            if eq.converged:
                self.q[i] = eq.joints
            out.append(eq.tensions + offsets)
        return np.concatenate(out)

    def residual(self, p: np.ndarray) -> np.ndarray:
        return self.tensions(p) - self.measured

    def jacobian(self, p: np.ndarray) -> np.ndarray:
        """∂(tensions)/∂p: the offsets' columns exactly (each adds to its cable at every
        rest), EA's and the loads' by forward differences."""
        base = self.tensions(p)
        jac = np.zeros((base.size, p.size))
        jac[:, self.n_ea:self.n_ea + N_CABLES] = np.tile(np.eye(N_CABLES), (len(self.rests), 1))
        for j in (*range(self.n_ea), *range(self.n_ea + N_CABLES, p.size)):
            step = 1e-5
            q = p.copy()
            q[j] += step
            jac[:, j] = (self.tensions(q) - base) / step
        return jac


def _fit(model: _Statics, p0: np.ndarray, free: np.ndarray, lower: np.ndarray,
         upper: np.ndarray):
    """least_squares over the ``free`` entries of p (the rest stay at p0): (p, jac, residual)."""
    from scipy.optimize import least_squares

    def full(pf: np.ndarray) -> np.ndarray:
        p = p0.copy()
        p[free] = pf
        return p

    result = least_squares(lambda pf: model.residual(full(pf)), p0[free],
                           jac=lambda pf: model.jacobian(full(pf))[:, free],
                           bounds=(lower[free], upper[free]), x_scale=1.0,
                           xtol=1e-8, ftol=1e-8, gtol=1e-8)
    p = p0.copy()
    p[free] = result.x
    return p, result.jac, result.fun


def fit_statics(arm: ArmParameters, runs: list[RunSignals], gravity: float = GRAVITY_M_S2,
                prior_offsets: np.ndarray | None = None,
                checkpoint: Callable[[], None] = lambda: None) -> StaticsFit:
    """EA, the sensors' offsets and the runs' loads from the tensions at rest (module doc);
    ``checkpoint()`` is called between equilibria (the caller's safe point for a stop)."""
    unsettled: list[tuple[int, float, float, float]] = []
    rests = find_rests(runs, unsettled=unsettled)
    if not rests:
        raise InputError("the runs have no rest (every slider still for "
                         f"{MIN_REST_S:g} s or longer, its tensions settled)"
                         + (f"; {len(unsettled)} still stretches had not settled: "
                            + unsettled_text(unsettled) if unsettled else "")
                         + ": nothing to calibrate the statics on")
    offsets0 = np.zeros(N_CABLES) if prior_offsets is None else np.asarray(prior_offsets, float)
    n_runs = len(runs)
    # the simplest grouping whose members the next finer one finds consistent: per module
    # first (one EA for the arm if its modules agree, else per cable if its cables differ)
    # — and only a grouping whose every EA the rests identify
    module = _fit_grouping(arm, rests, n_runs, "module", gravity, offsets0, None, checkpoint)
    chi2, bound = _consistency(module, "arm")
    tests = [("module", chi2, bound)]
    if chi2 <= bound or not _all_ea_identified(module):
        chosen = _fit_grouping(arm, rests, n_runs, "arm", gravity, offsets0, module, checkpoint)
    else:
        cable = _fit_grouping(arm, rests, n_runs, "cable", gravity, offsets0, module,
                              checkpoint)
        chi2, bound = _consistency(cable, "module")
        tests.append(("cable", chi2, bound))
        chosen = module if chi2 <= bound or not _all_ea_identified(cable) else cable
    model, estimates, p, rms, _ = chosen
    if not any(e.identified for e in estimates):
        raise ModelError("the runs' rests identify none of EA, the sensors' offsets and the "
                         "loads")
    log_factor, offsets, loads = model.split(p)
    prior = _Statics(arm, rests, len(runs), "arm", gravity)
    p_prior = np.concatenate([np.zeros(1), offsets0, loads / 100.0])
    return StaticsFit(model.grouping, model.ea0 * np.exp(log_factor[model.groups]), offsets, loads,
                      tuple(estimates), tuple(rests),
                      model.tensions(p).reshape(len(rests), N_CABLES),
                      prior.tensions(p_prior).reshape(len(rests), N_CABLES), rms,
                      tuple(tests), tuple(unsettled))


def unsettled_text(unsettled) -> str:
    """The still stretches left out, as a user reads them."""
    return "; ".join(f"run {r + 1} at {a:.2f}–{b:.2f} s (a tension's mean drifted "
                     f"{drift:.3f} N over its last half)" for r, a, b, drift in unsettled) + \
        " — give the runs longer rests (stream.settle_s; sim run and sim stiffness --settle-s)"


def _all_ea_identified(fit) -> bool:
    return all(e.identified for e in fit[1] if e.key.startswith("EA"))


def _consistency(fit, coarse: str) -> tuple[float, float]:
    """χ² of the fine grouping's identified log EA values about their coarse groups' weighted
    means, and its 99 % bound: are the finer groups told apart? (0, 0) when no group differs
    from its coarse group's mean by :data:`TELL_APART`."""
    from scipy.stats import chi2

    model, _, p, _, sigma = fit
    values, sd = p[:model.n_ea], sigma[:model.n_ea]
    ok = np.isfinite(sd) & (sd > 0)
    fine_groups = np.unique(model.groups)
    coarse_of = np.array([_ea_groups(coarse)[np.flatnonzero(model.groups == g)[0]]
                          for g in fine_groups])
    total, dof, spread = 0.0, 0, 0.0
    for c in np.unique(coarse_of):
        members = np.flatnonzero((coarse_of == c) & ok)
        if members.size < 2:
            continue
        w = 1.0 / sd[members] ** 2
        mean = float(np.sum(w * values[members]) / np.sum(w))
        total += float(np.sum(w * (values[members] - mean) ** 2))
        dof += members.size - 1
        spread = max(spread, float(np.max(np.abs(values[members] - mean))))
    if dof == 0 or spread < math.log1p(TELL_APART):
        return 0.0, 0.0   # nothing to tell apart, or differences too small to matter
    return total, float(chi2.ppf(0.99, dof))


def _fit_grouping(arm, rests, n_runs, grouping, gravity, offsets0, start=None,
                  checkpoint: Callable[[], None] = lambda: None):
    """One grouping's fit (from another's result ``start``, if given): (model, estimates,
    p, RMS, standard deviations)."""
    model = _Statics(arm, rests, n_runs, grouping, gravity, checkpoint)
    n = model.n_ea + N_CABLES + n_runs
    p0 = np.concatenate([np.zeros(model.n_ea), offsets0, np.full(n_runs, 0.5)])
    if start is not None:
        other, _, p_other, _, _ = start
        per_cable = p_other[:other.n_ea][other.groups]
        p0[:model.n_ea] = [per_cable[model.groups == g].mean() for g in range(model.n_ea)]
        p0[model.n_ea:] = p_other[other.n_ea:]
    lower = np.concatenate([np.full(model.n_ea, math.log(0.05)), np.full(N_CABLES, -np.inf),
                            np.zeros(n_runs)])
    upper = np.concatenate([np.full(model.n_ea, math.log(20.0)), np.full(N_CABLES, np.inf),
                            np.full(n_runs, 100.0)])
    # the widest interval each parameter may have, in the fit's own units
    limit = np.concatenate([np.full(model.n_ea, math.log1p(IDENTIFIABLE["ea"])),
                            np.full(N_CABLES, IDENTIFIABLE["offset"]),
                            np.full(n_runs, IDENTIFIABLE["load"] / 100.0)])
    # the noise of the rests' means: the floor of the residual
    floor = float(np.sqrt(np.mean([r.tension_se ** 2 for r in rests])))
    prior = np.concatenate([np.zeros(model.n_ea), offsets0, np.zeros(n_runs)])
    is_ea = np.arange(n) < model.n_ea
    p, jac, res = _fit(model, p0, np.ones(n, dtype=bool), lower, upper)
    cov, rms, unexcited = _covariance(jac * limit, res, floor)
    half = Z95 * np.sqrt(np.maximum(np.diag(cov), 0.0)) * limit
    loose = unexcited | ~(half <= limit)
    if (loose & is_ea).any():
        # an EA the rests cannot tell goes back to its prior, and the rest is fitted once more
        # (the offsets and the loads always are: fixed at a wrong value they would bias
        # every other value)
        free = ~(loose & is_ea)
        p, jac, res = _fit(model, np.where(free, p, prior), free, lower, upper)
        cov, rms, unexcited = _covariance(jac * limit[free], res, floor)
        half = np.full(n, np.inf)
        half[free] = Z95 * np.sqrt(np.maximum(np.diag(cov), 0.0)) * limit[free]
        loose = ~free
        loose[free] |= unexcited | ~(half[free] <= limit[free])
    free = ~loose
    half[loose] = np.inf
    p = np.where(loose & ~is_ea & (np.arange(n) < model.n_ea + N_CABLES), prior, p)
    sigma = half / Z95
    estimates = []
    ea0 = model.ea0
    for g in range(model.n_ea):
        cables = np.flatnonzero(model.groups == g)
        base = float(ea0[cables[0]])
        value = base * math.exp(p[g])
        name = {"arm": "EA of every cable", "module": f"EA of module {g + 1}",
                "cable": f"EA of cable {g + 1:02d}"}[grouping]
        estimates.append(Estimate(name, "N", value, base, value * math.expm1(half[g])
                                  if free[g] else math.inf, bool(free[g]), rms, "N"))
    for c in range(N_CABLES):
        i = model.n_ea + c
        estimates.append(Estimate(f"sim.tension_offset[{c}]", "N", float(p[i]),
                                  float(offsets0[c]), float(half[i]), bool(free[i]), rms, "N"))
    for r in range(n_runs):
        i = model.n_ea + N_CABLES + r
        estimates.append(Estimate(f"load of run {r + 1}", "g", 100.0 * float(p[i]), 0.0,
                                  100.0 * float(half[i]), bool(free[i]), rms, "N"))
    return model, estimates, p, rms, sigma


def _sliding_ticks(run: RunSignals, arm: ArmParameters):
    """ω (rad/s) of each motor from its measured velocity, and the ticks n where it slides
    from n to n + 1 in one direction."""
    omega = slider_to_motor_angle(run.v, arm)   # the same map, on velocities
    speed = SLIDING_SPEED_MM_S
    sliding = (np.abs(run.v[:-1]) > speed) & (np.abs(run.v[1:]) > speed) & \
        (np.sign(run.v[:-1]) == np.sign(run.v[1:]))
    h = np.diff(run.time)
    sliding &= (np.abs(h - np.median(h)) < 0.2 * np.median(h))[:, None]
    return omega, sliding, h


def fit_drive(arm: ArmParameters, runs: list[RunSignals], max_delay: int = MAX_DELAY_TICKS,
              prior_delay: int = 1, checkpoint: Callable[[], None] = lambda: None) -> DriveFit:
    """The drives' friction and the command's delay from the sliding ticks (module doc);
    ``prior_delay``: the config's ``sim.delay_ticks``, kept where the runs do not tell the
    delay; ``checkpoint()`` between the delays tried."""
    from scipy.optimize import least_squares

    m = arm.motor
    a = arm.arrays
    inertia, kt = a.output_inertia, a.torque_constant
    to_nm = a.lead * 1e-3 / (2.0 * math.pi)
    prior = np.array([m.viscous_friction, m.coulomb_friction, m.screw_friction])
    rows = []
    for r, run in enumerate(runs):
        omega, sliding, h = _sliding_ticks(run, arm)
        direction = np.asarray(m.direction)
        for d in range(max_delay + 1):
            if len(rows) <= d:
                rows.append([])
            n_idx, c_idx = np.nonzero(sliding[d:] if d else sliding)
            n_idx = n_idx + d
            if n_idx.size == 0:
                continue
            w1, w0 = omega[n_idx + 1, c_idx], omega[n_idx, c_idx]
            t = run.tension[n_idx, c_idx]
            i = run.current[n_idx - d, c_idx]
            lhs = inertia * (w1 - w0) / h[n_idx] - kt * i + direction[c_idx] * t * to_nm
            # lhs = −b·ω⁺ − sign(ω⁺)·(τ_c + μ·r_s·T): columns per unit of each prior
            cols = -np.stack([w1 * prior[0], np.sign(w1) * prior[1],
                              np.sign(w1) * t * prior[2] * m.screw_radius * 1e-3], axis=1)
            rows[d].append((lhs, cols, r, n_idx, c_idx, w1))
    if not rows or not any(rows[0]):
        raise InputError(f"the runs have no tick where a slider slides (faster than "
                         f"{SLIDING_SPEED_MM_S:g} mm/s): nothing to calibrate the drives on")
    fits = []
    for d, parts in enumerate(rows):
        checkpoint()
        if not parts:
            fits.append(None)
            continue
        lhs = np.concatenate([p[0] for p in parts])
        cols = np.concatenate([p[1] for p in parts])
        result = least_squares(lambda f: cols @ f - lhs, np.ones(3), bounds=(0.0, np.inf),
                               method="trf")
        fits.append((result, cols, lhs))
    rms = [math.sqrt(float(np.mean(f[0].fun ** 2))) if f else math.inf for f in fits]
    best = int(np.argmin(rms))
    result, cols, lhs = fits[best]
    cov, s, unexcited = _covariance(cols, result.fun)
    half = Z95 * np.sqrt(np.maximum(np.diag(cov), 0.0))
    factors = result.x
    keys = ("arm.motor.viscous_friction", "arm.motor.coulomb_friction",
            "arm.motor.screw_friction")
    units = ("N·m·s/rad", "N·m", "")
    estimates = []
    tan_lead = m.lead / (2.0 * math.pi * m.screw_radius)
    for j, key in enumerate(keys):
        ok = half[j] <= IDENTIFIABLE["friction"] and not unexcited[j] and \
            (j != 2 or factors[j] * prior[j] > tan_lead)
        estimates.append(Estimate(key, units[j], float(factors[j] * prior[j]) if ok else
                                  float(prior[j]), float(prior[j]),
                                  float(half[j] * prior[j]) if ok else math.inf, bool(ok), s,
                                  "N·m"))
    ordered = sorted(r for r in rms if math.isfinite(r))
    delay_ok = len(ordered) > 1 and ordered[1] > 1.02 * ordered[0]
    estimates.append(Estimate("sim.delay_ticks", "ticks",
                              float(best if delay_ok else prior_delay), float(prior_delay),
                              0.5 if delay_ok else math.inf, delay_ok, s, "N·m"))
    # the trace for the figure: the first run's most travelled cable, measured against model
    parts = rows[best]
    first = parts[0]
    lhs0, cols0, _, n_idx, c_idx, w1 = first
    cable = int(np.bincount(c_idx).argmax())
    pick = c_idx == cable
    run = runs[first[2]]
    h = np.diff(run.time)[n_idx[pick]]
    model_w1, prior_w1 = (w1[pick] + (cols0[pick] @ f - lhs0[pick]) * h / inertia
                          for f in (factors, np.ones(3)))
    trace = (run.time[n_idx[pick] + 1], cable, w1[pick], model_w1, prior_w1)
    return DriveFit(best, tuple(rms), tuple(estimates), rms[best], trace, int(lhs.size))


def calibrate(arm: ArmParameters, runs: list[RunSignals], gravity: float = GRAVITY_M_S2,
              prior_offsets: np.ndarray | None = None, prior_delay: int = 1,
              checkpoint: Callable[[], None] = lambda: None) -> Calibration:
    """Both fits on the runs; a fit the runs give nothing to is noted, not invented.
    ``prior_delay``: the config's ``sim.delay_ticks``; ``checkpoint()``: called often, the
    caller's safe point for a stop signal (the fits take a minute on long logs)."""
    if not runs:
        raise InputError("give at least one run to calibrate on")
    notes = []
    statics = drive = None
    try:
        statics = fit_statics(arm, runs, gravity, prior_offsets, checkpoint)
        if statics.unsettled:
            k = len(statics.unsettled)
            left = "1 rest left out, its" if k == 1 else f"{k} rests left out, their"
            notes.append(f"{left} tensions not settled: " + unsettled_text(statics.unsettled))
    except (InputError, ModelError) as e:
        notes.append(f"statics not calibrated: {e}")
    try:
        drive = fit_drive(arm, runs, prior_delay=prior_delay, checkpoint=checkpoint)
    except InputError as e:
        notes.append(f"drives not calibrated: {e}")
    if statics is None and drive is None:
        raise InputError("; ".join(notes))
    return Calibration(statics, drive, tuple(notes))


def _rigidity_uncertainty(arm: ArmParameters, statics: StaticsFit) -> tuple[float, ...]:
    """Each cable's relative uncertainty u of k = EA/ℓ after the fit (``arm.
    cable_rigidity_rel_uncertainty``): its EA's 95 % half-width over its value, exp(h) − 1
    for the fit's half-width h of log EA (the upper side), to 6 significant digits, capped at
    1; a cable whose EA the runs do not identify keeps the prior's."""
    ea = [e for e in statics.estimates if e.key.startswith("EA")]
    u = list(arm.cable_rigidity_rel_uncertainty)
    for c, g in enumerate(_ea_groups(statics.grouping)):
        if ea[g].identified:
            u[c] = min(1.0, float(f"{ea[g].half_width / ea[g].value:.6g}"))
    return tuple(u)


def calibrated_arm(arm: ArmParameters, calibration: Calibration) -> ArmParameters:
    """``arm`` with the identified values of ``calibration`` (the rest at their priors)."""
    changes: dict = {}
    motor: dict = {}
    if calibration.statics is not None:
        s = calibration.statics
        ea_ok = [e.identified for e in s.estimates if e.key.startswith("EA")]
        if any(ea_ok):
            ea = s.rigidity
            base = float(np.exp(np.mean(np.log(ea))))
            scale = np.round(ea / base, 6)
            changes["cable_rigidity"] = round(base, 3) if np.all(scale == 1.0) else base
            changes["cable_rigidity_scale"] = tuple(float(x) for x in scale)
            changes["cable_rigidity_rel_uncertainty"] = _rigidity_uncertainty(arm, s)
    if calibration.drive is not None:
        for e in calibration.drive.estimates:
            if e.identified and e.key.startswith("arm.motor."):
                motor[e.key.rsplit(".", 1)[1]] = e.value
    if motor:
        changes["motor"] = dataclasses.replace(arm.motor, **motor)
    return dataclasses.replace(arm, **changes)


__all__ = ["Calibration", "DriveFit", "Estimate", "Rest", "RunSignals", "StaticsFit",
           "calibrate", "calibrated_arm", "find_rests", "fit_drive", "fit_statics"]
