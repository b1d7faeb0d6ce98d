"""Planning cost with long boxes: O(samples) at any rate, K_a or K_j.

    .venv/bin/python bench/bench_long_boxes.py [--quick]

1. one 10 mm move planned and sampled (convolution_profile) at rates from 1 kHz to 1 MHz, and
   with K_j up to 1e9 (boxes of millions of samples): time and time per sample side by side;
   the per-sample cost must stay flat (goal: O(samples));
2. the edge cumulative (edge_cdf, running sums) against the np.convolve of the boxes it
   replaced (O(m_a·m_j)), on boxes the old way can still do in seconds;

Each figure is the median of several repetitions (the machine is shared and noisy).
"""

from __future__ import annotations

import argparse

import numpy as np
from timing import median_time

from cdmtool.planning.convolution import convolution_profile
from cdmtool.planning.discrete import edge_cdf
from cdmtool.planning.limits import MoveLimits


def convolved_cdf(boxes: tuple[int, ...]) -> np.ndarray:
    """The edge cumulative as it was computed before: np.convolve of the boxes."""
    kernel = np.ones(1, dtype=np.int64)
    for m in boxes:
        kernel = np.convolve(kernel, np.ones(m, dtype=np.int64))
    cdf = np.cumsum(kernel)
    return np.concatenate(([0.0], cdf / cdf[-1]))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="fewer repetitions, smaller cases")
    args = parser.parse_args()
    repeat = 3 if args.quick else 5

    print("1. a 10 mm move, planned and sampled")
    print(f"   {'case':<26}{'samples':>12}{'time [ms]':>12}{'ns/sample':>12}")
    cases = [("rate 1 kHz", 1e3, MoveLimits()), ("rate 100 kHz", 1e5, MoveLimits()),
             ("rate 1 MHz", 1e6, MoveLimits()), ("K_j = 1e3, 1 kHz", 1e3, MoveLimits(k_j=1e3)),
             ("K_j = 1e9, 1 kHz", 1e3, MoveLimits(k_j=1e9)),
             ("K_a = 100, 100 kHz", 1e5, MoveLimits(k_a=100.0))]
    if args.quick:
        cases = [c for c in cases if c[1] < 1e6]
    for name, rate, lim in cases:
        n = convolution_profile([10.0], lim, rate).n_samples
        t = median_time(lambda: convolution_profile([10.0], lim, rate), repeat)
        print(f"   {name:<26}{n:>12,}{t * 1e3:>12.1f}{t / n * 1e9:>12.1f}")

    print("2. edge cumulative of boxes (m_a, m_j): running sums vs np.convolve (before)")
    print(f"   {'boxes':<26}{'running [ms]':>14}{'convolve [ms]':>15}{'ratio':>9}")
    for boxes in ((3_000, 1_000), (30_000, 10_000)) if args.quick else \
            ((3_000, 1_000), (30_000, 10_000), (100_000, 30_000)):
        ours = median_time(lambda: edge_cdf(boxes), repeat)
        old = median_time(lambda: convolved_cdf(boxes), 1 if boxes[0] > 30_000 else repeat)
        assert np.array_equal(edge_cdf(boxes), convolved_cdf(boxes))
        print(f"   {str(boxes):<26}{ours * 1e3:>14.2f}{old * 1e3:>15.1f}{old / ours:>8.0f}x")


if __name__ == "__main__":
    from timing import record_results

    record_results(main)
