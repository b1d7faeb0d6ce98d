"""Fig. 9 (``sim run --plot``) of a long run: every sample drawn against the min/max envelope.

    .venv/bin/python bench/bench_loop_figure.py [--quick]

A 12-cable move of ~60 s at 1 kHz (--quick: ~10 s) with a measured velocity of synthetic
noise; prints the time to draw and write the PNG with every sample and with
:func:`cdmtool.io.loop_figures.envelope` (at most MAX_POINTS points a line), side by side.
"""

from __future__ import annotations

import argparse
import tempfile
from pathlib import Path
from unittest import mock

import numpy as np
from timing import median_time

from cdmtool.analysis.tracking import motion_phases
from cdmtool.io import loop_figures
from cdmtool.planning.convolution import convolution_profile
from cdmtool.planning.limits import MoveLimits


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true")
    args = parser.parse_args()
    limits = MoveLimits(v_max=0.34 if not args.quick else 2.0)
    profile = convolution_profile(np.linspace(-20, 20, 12), limits)
    measured = profile.velocity + np.random.default_rng(0).normal(0, 0.005,
                                                                   profile.velocity.shape)
    phases = motion_phases(profile.velocity, profile.acceleration, limits)
    repeat = 1 if not args.quick else 2
    with tempfile.TemporaryDirectory() as d:
        def draw() -> None:
            loop_figures.plot_tracking(Path(d) / "fig9.png", profile.time, measured,
                                       profile.velocity, phases)

        thinned = median_time(draw, repeat)
        with mock.patch.object(loop_figures, "MAX_POINTS", 10**12):
            every = median_time(draw, repeat)
    print(f"Fig. 9 of a {profile.n_samples / 1000:.1f} s run ({profile.n_samples} samples, "
          f"12 cables)")
    print(f"  every sample      {every:6.2f} s")
    print(f"  envelope ({loop_figures.MAX_POINTS} pts) {thinned:6.2f} s   "
          f"({every / thinned:.1f}× faster)")


if __name__ == "__main__":
    from timing import record_results

    record_results(main)
