"""Job files for ``cdmtool plan batch``: a TOML list of moves.

    [defaults]                # optional: any key below except name, for every move
    rate_hz = 1000.0

    [[move]]
    name = "ultra-long"       # letters, digits, '.', '_' and '-'; names the output files
    displacements = [30.0]    # mm, one per cable, either sign
    v_max = 6.0               # optional: v_max, a_max, j_max, k_a, k_j (planner.limits)
    sync = "phase"            # optional: rate_hz, sync, suppress_hz, method, compare

    [[move]]                  # or the 12 cables from the arm model, between two poses:
    name = "bend"
    to_joints_deg = [0, 20, 0, 0, 0, 15, 0, 0]   # or to_point_mm = [380, 0, 60]
    from_joints_deg = [0, 0, 0, 0, 0, 0, 0, 0]   # optional (default straight)
    slider_map = "static"     # optional: static or kinematic

Limits and options a move does not give come from ``[defaults]``, then from the config.
"""

from __future__ import annotations

import dataclasses
import re
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from cdmtool.errors import CdmError, InputError
from cdmtool.io.config import Config, build, read_toml
from cdmtool.params import check_number
from cdmtool.planning.limits import MoveLimits
from cdmtool.planning.methods import METHODS, MoveRequest, check_methods

if TYPE_CHECKING:
    from cdmtool.model.poses import PoseMove

_LIMIT_KEYS = tuple(f.name for f in dataclasses.fields(MoveLimits))
_OPTION_KEYS = ("rate_hz", "sync", "suppress_hz", "method", "compare")
_POSE_KEYS = ("to_joints_deg", "to_point_mm", "from_joints_deg", "slider_map")
_MOVE_KEYS = ("name", "displacements") + _POSE_KEYS + _LIMIT_KEYS + _OPTION_KEYS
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


def _pose(where: str, entry: dict[str, Any], config: Config) -> PoseMove:
    """The move between the poses a job entry gives (the arm model's displacements)."""
    from cdmtool.model.poses import (
        pose_move,  # the model loads only for jobs that need it
    )
    if "displacements" in entry:
        raise InputError(f"{where}: give displacements or a pose (to_joints_deg, to_point_mm), "
                         "not both")
    if ("to_joints_deg" in entry) == ("to_point_mm" in entry):
        raise InputError(f"{where}: give one of to_joints_deg and to_point_mm")
    to_joints = entry.get("to_joints_deg")
    to_point = entry.get("to_point_mm")
    start = entry.get("from_joints_deg")
    mapping = entry.get("slider_map", "static")
    return pose_move(
        config.arm,
        None if to_joints is None else np.radians(_numbers(where, "to_joints_deg", to_joints, 8)),
        None if to_point is None else _numbers(where, "to_point_mm", to_point, 3),
        None if start is None else np.radians(_numbers(where, "from_joints_deg", start, 8)),
        mapping)


def _move(where: str, entry: dict[str, Any], config: Config) -> MoveJob:
    settings = config.planner
    unknown = [k for k in entry if k not in _MOVE_KEYS]
    if unknown:
        raise InputError(f"{where}: unknown key '{unknown[0]}' (known: {', '.join(_MOVE_KEYS)})")
    name = entry.get("name")
    if not isinstance(name, str) or not _NAME.match(name):
        raise InputError(f"{where}: name must be a word of letters, digits, '.', '_' or '-' "
                         f"(got {name!r})")
    pose = _pose(where, entry, config) if any(k in entry for k in _POSE_KEYS) else None
    if pose is not None:
        displacements = pose.displacements.tolist()
    else:
        disp = entry.get("displacements")
        if isinstance(disp, (int, float)) and not isinstance(disp, bool):
            disp = [disp]
        if not isinstance(disp, list) or not disp:
            raise InputError(f"{where}: displacements must be a list of numbers in mm "
                             f"(got {disp!r}), or give to_joints_deg or to_point_mm")
        displacements = [_number(where, "displacements", x) for x in disp]
    limits = build(MoveLimits, {k: entry[k] for k in _LIMIT_KEYS if k in entry},
                   error=InputError, base=settings.limits)
    rate = entry.get("rate_hz", settings.rate_hz)  # MoveRequest checks it, and suppress_hz
    sync = entry.get("sync", settings.sync)
    suppress = entry.get("suppress_hz")
    method = entry.get("method", "convolution")
    compare = entry.get("compare", [])
    if isinstance(compare, str):
        compare = [compare]
    if not isinstance(method, str) or not isinstance(compare, list) \
            or not all(isinstance(c, str) for c in compare):
        raise InputError(f"{where}: method must be one of {', '.join(METHODS)} and compare a "
                         "list of them")
    check_methods(method, tuple(compare))
    request = MoveRequest(displacements, limits, rate, sync, suppress, settings.jacobian)
    return MoveJob(name, request, method, tuple(compare), pose)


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
    bad = [k for k in defaults if k not in _MOVE_KEYS or k == "name"]
    if bad:
        raise InputError(f"job file {path}: [defaults]: unknown key '{bad[0]}'")
    jobs = []
    for i, entry in enumerate(moves, start=1):
        where = f"job file {path}: move {i}" + (f" ({entry['name']!r})" if "name" in entry else "")
        try:
            jobs.append(_move(where, {**defaults, **entry}, config))
        except CdmError as e:
            message = str(e)
            raise type(e)(message if message.startswith(where) else f"{where}: {message}") from None
    names = [j.name for j in jobs]
    dupes = sorted({n for n in names if names.count(n) > 1})
    if dupes:
        raise InputError(f"job file {path}: move name {dupes[0]!r} is used twice")
    return jobs
