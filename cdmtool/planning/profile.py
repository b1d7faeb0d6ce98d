"""The sampled profile every planner returns, and its summary.
"""

from __future__ import annotations

import dataclasses
from typing import Any

import numpy as np


@dataclasses.dataclass(frozen=True)
class Profile:
    """Sampled cable motion: arrays of shape (n_samples, n_cables), cables in mm.

    Sample 0 is at t = 0 and at rest; the samples are spaced by ``period``; the last sample is
    at rest too (zero velocity, acceleration and jerk). Sample n holds over [nT, (n+1)T) from
    the move's start: its ``velocity`` is the velocity over that period, its ``position``
    where the period ends (the running sum of the velocities, T·Σ_{k≤n} v_k: a controller
    told it at its tick nT is told where to be by the next tick), its ``acceleration`` and
    ``jerk`` the steps at nT (backward differences).
    """

    method: str
    period: float
    position: np.ndarray
    velocity: np.ndarray
    acceleration: np.ndarray
    jerk: np.ndarray
    displacement: np.ndarray
    #: the paper's displacement case of each cable under the limits (Section 3.2)
    cases: tuple[str, ...]
    #: duration of the continuous-time plan, where the method has one
    continuous_duration: float | None = None
    #: method-specific facts (synchronization, suppression, discrete durations, notes)
    details: dict[str, Any] = dataclasses.field(default_factory=dict)
    #: method-specific facts per cable (the convolution planner's phase times)
    cable_details: tuple[dict[str, Any], ...] = ()
    #: the sample rate as asked (Hz); times are sample counts over it, so that they print as
    #: given (1884 samples at 1 kHz: 1.884 s). Default: 1/period.
    sample_rate_hz: float | None = None

    @property
    def n_samples(self) -> int:
        return int(self.velocity.shape[0])

    @property
    def n_cables(self) -> int:
        return int(self.velocity.shape[1])

    @property
    def rate_hz(self) -> float:
        return self.sample_rate_hz if self.sample_rate_hz is not None else 1.0 / self.period

    @property
    def time(self) -> np.ndarray:
        """Time of each sample, i/rate (s)."""
        return np.arange(self.n_samples) / self.rate_hz

    @property
    def duration(self) -> float:
        """Time of the last sample in motion, over all cables."""
        return float(self.cable_durations().max())

    def cable_durations(self) -> np.ndarray:
        """Time of each cable's last sample in motion (velocity, acceleration or jerk ≠ 0)."""
        moving = (self.velocity != 0) | (self.acceleration != 0) | (self.jerk != 0)
        last = np.where(moving.any(axis=0),
                        self.n_samples - 1 - np.argmax(moving[::-1], axis=0), 0)
        return last / self.rate_hz

    def summary(self) -> dict[str, Any]:
        """The machine-readable summary printed by ``--json`` (docs/commands.md, "JSON output")."""
        durations = self.cable_durations()
        peak_v = np.abs(self.velocity).max(axis=0)
        peak_a = np.abs(self.acceleration).max(axis=0)
        peak_j = np.abs(self.jerk).max(axis=0)
        error = self.position[-1] - self.displacement
        cables = [
            {
                "cable": i + 1,
                "displacement_mm": float(self.displacement[i]),
                "case": self.cases[i],
                "duration_s": float(durations[i]),
                "peak_velocity_mm_s": float(peak_v[i]),
                "peak_acceleration_mm_s2": float(peak_a[i]),
                "peak_jerk_mm_s3": float(peak_j[i]),
                "final_position_error_mm": float(error[i]),
                **(self.cable_details[i] if self.cable_details else {}),
            }
            for i in range(self.n_cables)
        ]
        out: dict[str, Any] = {
            "method": self.method,
            "duration_s": self.duration,
            "continuous_duration_s": self.continuous_duration,
            "rate_hz": self.rate_hz,
            "samples": self.n_samples,
        }
        out.update(self.details)
        out["cables"] = cables
        return out
