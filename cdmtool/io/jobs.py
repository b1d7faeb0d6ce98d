"""Job files for ``cdmtool plan batch``: a TOML list of moves.

    [defaults]                # optional: any key below except name, for every move it applies to
    rate_hz = 1000.0

    [[move]]
    name = "ultra-long"       # letters, digits, '.', '_' and '-'; names the output files
    displacements = [20.0]    # mm, one per cable (at most 12), either sign, within the travel
    v_max = 6.0               # optional: v_max, a_max, j_max, k_a, k_j (planner.limits)
    sync = "phase"            # optional: rate_hz, sync, suppress_hz, method, compare

    [[move]]                  # or the 12 cables from the arm model, between two poses:
    name = "bend"
    to_joints_deg = [0, 20, 0, 0, 0, 15, 0, 0]   # or to_point_mm = [380, 0, 60]
    from_joints_deg = [0, 0, 0, 0, 0, 0, 0, 0]   # optional (default straight)
    slider_map = "static"     # optional: static or kinematic
    gravity = 9.81            # optional (m/s², the static map only)

Limits and options a move does not give come from ``[defaults]``, then from the config. Every
``plan move`` option that describes the move has a key here (:data:`MOVE_KEYS`). A key that
does not apply to its move (a pose key with displacements, gravity with the kinematic map, the
limits the Jacobian baseline does not use) is an error when the move gives it; ``[defaults]``
keys apply to the moves they concern.
"""

from __future__ import annotations

import dataclasses
import re
from collections.abc import Callable, Collection, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from cdmtool.config import Config, build, read_toml, renamed
from cdmtool.errors import CdmError, InputError
from cdmtool.io.profiles import PROFILE_SUFFIXES
from cdmtool.model.parameters import check_slider_travel, motor_speed_limit
from cdmtool.params import check_number
from cdmtool.planning.limits import MoveLimits
from cdmtool.planning.methods import METHODS, MoveRequest, check_methods

if TYPE_CHECKING:
    from cdmtool.model.poses import PoseMove

LIMIT_KEYS = tuple(f.name for f in dataclasses.fields(MoveLimits))
OPTION_KEYS = ("rate_hz", "sync", "suppress_hz", "method", "compare")
#: the keys of a move given as poses (the target, then how the poses become sliders)
POSE_KEYS = ("to_joints_deg", "to_point_mm", "from_joints_deg", "slider_map", "gravity")
MOVE_KEYS = ("name", "displacements") + POSE_KEYS + LIMIT_KEYS + OPTION_KEYS
#: what the Jacobian baseline does not use (it knows v_max only and plans each cable alone)
_NOT_JACOBIAN = ("a_max", "j_max", "k_a", "k_j", "sync")
#: the files ``plan batch`` writes per move (``<name><suffix>``: the profile in either format,
#: its sidecar, its figure) and once per batch
MOVE_FILE_SUFFIXES = (*PROFILE_SUFFIXES, ".json", ".png")
BATCH_FILES = ("summary.csv",)
_NAME = re.compile(r"^[A-Za-z0-9][A-Za-z0-9._-]*$")


@dataclasses.dataclass(frozen=True)
class MoveJob:
    """One move of a job file, fully resolved."""

    name: str
    request: MoveRequest
    method: str = "convolution"
    compare: tuple[str, ...] = ()
    #: the poses the displacements came from, if the move was given as poses
    pose: PoseMove | None = None


def _number(where: str, key: str, value: Any) -> float:
    return check_number(f"{where}: {key}", value)


def _numbers(where: str, key: str, value: Any, count: int) -> list[float]:
    if not isinstance(value, list) or len(value) != count:
        raise InputError(f"{where}: {key} must be a list of {count} numbers (got {value!r})")
    return [_number(where, key, x) for x in value]


def check_applicable(given: Collection[str], *, pose: bool, mapping: str, method: str,
                     compare: Sequence[str], name: Callable[[str], str] = str) -> None:
    """Refuse a move key (or the ``plan move`` option of it) given for a move it does not apply
    to: pose keys with displacements, gravity with the kinematic map, a compared method that is
    already the method, limits the Jacobian baseline does not use. ``given``: the keys the user
    set for this move; ``name``: what the user typed for a key (the CLI's option names)."""
    def refuse(key: str, why: str) -> None:
        raise InputError(f"{name(key)} {why}")

    if not pose:
        for key in ("from_joints_deg", "slider_map", "gravity"):
            if key in given:
                refuse(key, f"applies to a move given as a pose ({name('to_joints_deg')} or "
                            f"{name('to_point_mm')}), not to {name('displacements')}")
    elif "gravity" in given and mapping != "static":
        refuse("gravity", f"applies to the static slider map only, not to {name('slider_map')} "
                          f"{mapping}")
    if "compare" in given and method in compare:
        refuse("compare", f"lists {method}, which is already the {name('method')}")
    if set(compare) | {method} == {"jacobian"}:
        for key in _NOT_JACOBIAN:
            if key in given:
                refuse(key, "does not apply to the jacobian method (it uses v_max only and "
                            "plans each cable alone)")


def move_request(config: Config, displacements: Any, limits: dict[str, Any],
                 rate_hz: Any = None, sync: Any = None, suppress_hz: Any = None) -> MoveRequest:
    """The request of one move (``plan move`` and every job-file move): the limits and options
    it does not give from the config; at most the arm's 12 cables, each within the slider
    travel of X = 0 (``arm.slider_travel``), where the move is taken to start, and its profile
    no faster than the motor (:func:`~cdmtool.model.parameters.motor_speed_limit`)."""
    settings = config.planner
    check_slider_travel(displacements, config.arm, "displacement")
    return MoveRequest(displacements, build(MoveLimits, limits, error=InputError,
                                            base=settings.limits),
                       settings.rate_hz if rate_hz is None else rate_hz,
                       settings.sync if sync is None else sync, suppress_hz, settings.jacobian,
                       motor_speed_limit(config.arm.motor))


def _pose(where: str, entry: dict[str, Any], config: Config) -> PoseMove:
    """The move between the poses a job entry gives (the arm model's displacements)."""
    from cdmtool.model.poses import (
        pose_move,  # the model loads only for jobs that need it
    )
    to_joints = entry.get("to_joints_deg")
    to_point = entry.get("to_point_mm")
    start = entry.get("from_joints_deg")
    gravity = {} if "gravity" not in entry else {  # else the model's default
        "gravity": _number(where, "gravity", entry["gravity"])}
    return pose_move(
        config.arm,
        None if to_joints is None else np.radians(_numbers(where, "to_joints_deg", to_joints, 8)),
        None if to_point is None else _numbers(where, "to_point_mm", to_point, 3),
        None if start is None else np.radians(_numbers(where, "from_joints_deg", start, 8)),
        entry.get("slider_map", "static"), **gravity)


_TARGET_KEYS = ("displacements", "to_joints_deg", "to_point_mm")


def _move(where: str, own: dict[str, Any], defaults: dict[str, Any], config: Config) -> MoveJob:
    """One move: its own keys (``own``) over ``[defaults]`` (whose target keys, displacements
    or a pose, apply only to a move that gives none)."""
    unknown = [k for k in own if k not in MOVE_KEYS]
    if unknown:
        raise InputError(f"{where}: unknown key '{unknown[0]}' (known: {', '.join(MOVE_KEYS)})")
    if any(k in own for k in _TARGET_KEYS):
        defaults = {k: v for k, v in defaults.items() if k not in _TARGET_KEYS}
    entry = {**defaults, **own}
    name = entry.get("name")
    if not isinstance(name, str) or not _NAME.match(name):
        raise InputError(f"{where}: name must be a word of letters, digits, '.', '_' or '-' "
                         f"(got {name!r})")
    targets = [k for k in _TARGET_KEYS if k in entry]
    if len(targets) != 1:
        got = f" (got {' and '.join(targets)})" if targets else ""
        raise InputError(f"{where}: give one of displacements, to_joints_deg and to_point_mm{got}")
    method = entry.get("method", "convolution")
    compare = entry.get("compare", [])
    if isinstance(compare, str):
        compare = [compare]
    if not isinstance(method, str) or not isinstance(compare, list) \
            or not all(isinstance(c, str) for c in compare):
        raise InputError(f"{where}: method must be one of {', '.join(METHODS)} and compare a "
                         "list of them")
    check_methods(method, tuple(compare))
    is_pose = targets[0] != "displacements"
    check_applicable(set(own), pose=is_pose, mapping=entry.get("slider_map", "static"),
                     method=method, compare=compare)
    compare = tuple(dict.fromkeys(c for c in compare if c != method))  # defaults' merged
    pose = _pose(where, entry, config) if is_pose else None
    if pose is not None:
        displacements = pose.displacements.tolist()
    else:
        disp = entry["displacements"]
        if isinstance(disp, (int, float)) and not isinstance(disp, bool):
            disp = [disp]
        if not isinstance(disp, list) or not disp:
            raise InputError(f"{where}: displacements must be a list of numbers in mm "
                             f"(got {disp!r}), or give to_joints_deg or to_point_mm")
        displacements = [_number(where, "displacements", x) for x in disp]
    with renamed({"rate": "rate_hz"}):
        request = move_request(config, displacements,
                               {k: entry[k] for k in LIMIT_KEYS if k in entry},
                               entry.get("rate_hz"), entry.get("sync"), entry.get("suppress_hz"))
    return MoveJob(name, request, method, compare, pose)


def check_file_names(names: Sequence[str], where: str) -> None:
    """Refuse move names whose files (``<name>.csv``, ``.json``, ``.png``) would overwrite each
    other or the batch's own (``summary.csv``), also where case is not told apart."""
    owners = {f.casefold(): "the batch" for f in BATCH_FILES}
    for i, name in enumerate(names):
        if name in names[:i]:
            raise InputError(f"{where}: move name {name!r} is used twice")
        for suffix in MOVE_FILE_SUFFIXES:
            file = name + suffix
            owner = owners.setdefault(file.casefold(), f"move {name!r}")
            if owner != f"move {name!r}":
                raise InputError(f"{where}: move {name!r} would write {file}, as {owner} does "
                                 "(move names must differ from each other and from summary, "
                                 "also in case)")


def load_job(path: str | Path, config: Config) -> list[MoveJob]:
    """Every move of a job file, validated before anything is planned."""
    data = read_toml(path, "job file")
    unknown = [k for k in data if k not in ("defaults", "move")]
    if unknown:
        raise InputError(f"job file {path}: unknown key '{unknown[0]}' (known: defaults, move)")
    defaults = data.get("defaults", {})
    moves = data.get("move", [])
    if not isinstance(defaults, dict):
        raise InputError(f"job file {path}: [defaults] must be a table")
    if not isinstance(moves, list) or not moves or not all(isinstance(m, dict) for m in moves):
        raise InputError(f"job file {path}: give at least one [[move]] table")
    bad = [k for k in defaults if k not in MOVE_KEYS or k == "name"]
    if bad:
        raise InputError(f"job file {path}: [defaults]: unknown key '{bad[0]}'")
    jobs = []
    for i, entry in enumerate(moves, start=1):
        where = f"job file {path}: move {i}" + (f" ({entry['name']!r})" if "name" in entry else "")
        try:
            jobs.append(_move(where, entry, defaults, config))
        except CdmError as e:
            message = str(e)
            raise type(e)(message if message.startswith(where) else f"{where}: {message}") from None
    check_file_names([j.name for j in jobs], f"job file {path}")
    return jobs
