"""Profile writing: ours (pyarrow CSV, Parquet) beside pandas ``to_csv`` on the same data, the
write/plan ratio of a long profile, and the whole-process time of a 10,000-move batch.

    .venv/bin/python bench/bench_io.py [--quick]

Prints the figures side by side; medians of the repeats. Nothing is timed in the tests.
"""

from __future__ import annotations

import argparse
import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
from timing import median_time

from cdmtool.io.profiles import profile_frame, write_profile
from cdmtool.planning.convolution import convolution_profile
from cdmtool.planning.limits import MoveLimits
from cdmtool.runtime.memory import keep_freed_memory


def pandas_csv(profile, path: Path) -> None:
    """What cdmtool wrote before: pandas ``to_csv`` at 15 significant digits."""
    profile_frame(profile).to_csv(path, index=False, float_format="%.15g", lineterminator="\n")


def throughput(name: str, seconds: float, path: Path, rows: int) -> str:
    size = path.stat().st_size / 1e6
    return (f"{name:<26} {seconds * 1e3:9.1f} ms {size / seconds:8.1f} MB/s "
            f"{rows / seconds / 1e6:7.2f} M rows/s  ({size:.0f} MB)")


def bench_writers(folder: Path, repeats: int, rows_wanted: int) -> None:
    # 12 cables, 49 columns: rows_wanted samples
    v_max = 25.0 / (rows_wanted / 1000.0)
    limits = MoveLimits(v_max=v_max, a_max=20.0, j_max=200.0)
    profile = convolution_profile(np.linspace(-25, 25, 12), limits, 1000.0)
    rows = profile.n_samples
    print(f"write a 12-cable profile: {rows:,} rows × {1 + 4 * 12} columns")
    csv, parquet, old = folder / "p.csv", folder / "p.parquet", folder / "old.csv"
    t_csv = median_time(lambda: write_profile(profile, csv, {}), repeats)
    t_parquet = median_time(lambda: write_profile(profile, parquet, {}), repeats)
    t_pandas = median_time(lambda: pandas_csv(profile, old), max(1, repeats // 3))
    print(throughput("ours, CSV (pyarrow)", t_csv, csv, rows))
    print(throughput("ours, Parquet", t_parquet, parquet, rows))
    print(throughput("pandas to_csv %.15g", t_pandas, old, rows))
    print(f"CSV speed-up over pandas: {t_pandas / t_csv:.1f}×")


def bench_write_vs_plan(folder: Path, repeats: int, rows_wanted: int) -> None:
    """The brief's case: one cable, 3.3 million samples (plan, then write)."""
    limits = MoveLimits(v_max=25.0 / (rows_wanted / 1000.0), a_max=20.0, j_max=200.0)
    plan = median_time(lambda: convolution_profile([25.0], limits, 1000.0), repeats)
    profile = convolution_profile([25.0], limits, 1000.0)
    csv, parquet, old = folder / "long.csv", folder / "long.parquet", folder / "long_old.csv"
    write = median_time(lambda: write_profile(profile, csv, {}), repeats)
    write_pq = median_time(lambda: write_profile(profile, parquet, {}), repeats)
    t_pandas = median_time(lambda: pandas_csv(profile, old), 1)
    print(f"\none cable, {profile.n_samples:,} samples (the planner alone {plan:.3f} s):")
    for name, seconds in (("ours, CSV", write), ("ours, Parquet", write_pq),
                          ("pandas to_csv %.15g", t_pandas)):
        print(f"  write {name:<20} {seconds:6.2f} s = {seconds / plan:5.1f}× planning")
    print("whole process, `cdmtool plan move -d 25 --vmax …` (goal: writing ≤ 3× planning):")
    base = [sys.executable, "-m", "cdmtool", "plan", "move", "-d", "25", "--vmax",
            f"{limits.v_max!r}", "--json"]
    times = {}
    for name, extra in (("no output", []), ("-o p.csv", ["-o", str(csv)]),
                        ("-o p.parquet", ["-o", str(parquet)])):
        times[name] = median_time(lambda: subprocess.run(base + extra, check=True,
                                                   stdout=subprocess.DEVNULL,
                                                   stderr=subprocess.DEVNULL), repeats)
    for name, seconds in times.items():
        cost = seconds - times["no output"]
        text = "" if name == "no output" else \
            f"  writing {cost:.2f} s = {cost / times['no output']:.1f}× planning"
        print(f"  {name:<14} {seconds:6.2f} s{text}")


def bench_batch(folder: Path, moves: int) -> None:
    rng = np.random.default_rng(7)
    job = folder / "many.toml"
    lines = []
    for i, d in enumerate(rng.uniform(-20, 20, size=(moves, 3))):
        lines += ["[[move]]", f'name = "m{i:05d}"',
                  "displacements = [" + ", ".join(f"{x:.3f}" for x in d) + "]"]
    job.write_text("\n".join(lines) + "\n")
    print(f"\nbatch of {moves:,} 3-cable moves, whole process (`cdmtool plan batch`):")
    for run, args in enumerate((["-j", "1"], [], ["--format", "parquet"])):
        out = folder / f"out{run}"
        command = [sys.executable, "-m", "cdmtool", "plan", "batch", str(job), "-o", str(out),
                   *args]
        start = time.perf_counter()
        subprocess.run(command, check=True, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        seconds = time.perf_counter() - start
        size = sum(p.stat().st_size for p in out.iterdir()) / 1e6
        shutil.rmtree(out)
        label = " ".join(args) or f"-j {os.cpu_count()} (default)"
        print(f"  {label:<22} {seconds:7.1f} s  {moves / seconds:7.0f} moves/s  ({size:.0f} MB)")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="smaller data, fewer repeats")
    parser.add_argument("--only", choices=("writers", "long", "batch"), help="one part only")
    args = parser.parse_args()
    keep_freed_memory()
    repeats = 2 if args.quick else 5
    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(tmp)
        if args.only in (None, "writers"):
            bench_writers(folder, repeats, 20_000 if args.quick else 100_000)
        if args.only in (None, "long"):
            bench_write_vs_plan(folder, repeats, 300_000 if args.quick else 3_333_000)
        if args.only in (None, "batch"):
            bench_batch(folder, 500 if args.quick else 10_000)


if __name__ == "__main__":
    from timing import record_results

    record_results(main)
