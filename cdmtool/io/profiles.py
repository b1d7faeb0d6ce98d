"""Profile files: plain CSV (readable by ``pandas.read_csv`` with no options) and a JSON
sidecar with the same stem holding the planner, limits, rate, case per cable and duration."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import pandas as pd

from cdmtool.errors import InputError
from cdmtool.io.files import atomic_output, write_json
from cdmtool.planning.profile import Profile

QUANTITIES = (
    ("position", "mm"),
    ("velocity", "mm_s"),
    ("acceleration", "mm_s2"),
    ("jerk", "mm_s3"),
)


def column(cable: int, quantity: str) -> str:
    """The CSV column of a cable's quantity, e.g. ``cable03_velocity_mm_s`` (cables from 1)."""
    unit = dict(QUANTITIES)[quantity]
    return f"cable{cable:02d}_{quantity}_{unit}"


def profile_frame(profile: Profile) -> pd.DataFrame:
    """The profile as a table: ``time_s`` then, per cable, position, velocity, acceleration, jerk."""
    data = {"time_s": profile.time}
    for i in range(profile.n_cables):
        for quantity, _ in QUANTITIES:
            data[column(i + 1, quantity)] = getattr(profile, quantity)[:, i]
    return pd.DataFrame(data)


def sidecar_path(path: str | Path) -> Path:
    return Path(path).with_suffix(".json")


def check_profile_path(path: str | Path) -> Path:
    path = Path(path)
    if path.suffix.lower() != ".csv":
        raise InputError(f"profile output {path} must end in .csv")
    return path


def write_profile(profile: Profile, path: str | Path, metadata: dict[str, Any]) -> tuple[Path, Path]:
    """Write the CSV and its JSON sidecar; returns both paths."""
    path = check_profile_path(path)
    sidecar = sidecar_path(path)
    with atomic_output(path) as f:
        profile_frame(profile).to_csv(f, index=False, float_format="%.15g", lineterminator="\n")
    write_json(sidecar, metadata)
    return path, sidecar


def profile_metadata(profile: Profile, limits: Any) -> dict[str, Any]:
    """The sidecar's content: the planner, its limits, the rate and the profile's summary."""
    from cdmtool import __version__
    from cdmtool.io.config import to_dict

    summary = profile.summary()
    summary.pop("method")
    return {
        "cdmtool_version": __version__,
        "planner": profile.method,
        "limits": to_dict(limits),
        **summary,
    }
