"""The closed loop's building blocks: the controller tick and the run-log writer.

    .venv/bin/python bench/bench_control.py [--quick]

1. one impedance-controller tick for the 12 cables (filter, admittance Eqs. 31–33, velocity
   loop, C610 quantization; goal ≤ 50 µs);
2. the writer process's work for a tick, in this process on the same ticks, before (a dict,
   ``orjson.dumps`` and mcap's ``Writer.add_message`` a tick, zstd level 3) and now (a block
   at a time: :func:`cdmtool.runlog.messages.write_ticks`, zstd level 1), with the file sizes;
3. sustained run-log writing through :class:`~cdmtool.runlog.writer.RunLogWriter`: ticks
   written per second (goal ≥ 70,000), and the slowest hand-over;
4. raw CAN frames beside 1,000 ticks/s: 20 frames a tick through ``frame()`` (goal ≥ 20,000
   frames/s written), and what a ``frame()`` call costs the loop.

The ticks are random walks at full float64 precision, as a run's values are (constant values,
as this benchmark used until now, compress 50× and hide zstd's cost).
"""

from __future__ import annotations

import argparse
import io
import resource
import tempfile
import time
from pathlib import Path

import numpy as np
import orjson
import zstandard
from timing import median_time

from cdmtool.control.controller import ImpedanceController
from cdmtool.control.settings import ControlSettings
from cdmtool.formats import mcap_records
from cdmtool.model.parameters import ArmParameters
from cdmtool.runlog import messages as runlog_messages
from cdmtool.runlog.schema import TICK_CABLE_FIELDS, TICK_SCALAR_FIELDS
from cdmtool.runlog.blocks import BLOCK_TICKS
from cdmtool.runlog.writer import RunLogWriter


def bench_controller(ticks: int, repeat: int) -> None:
    ctl = ImpedanceController(ControlSettings(), ArmParameters())
    rng = np.random.default_rng(1)
    x, v = rng.normal(size=12), rng.normal(size=12)
    tension, desired = 20.0 + rng.normal(size=12), np.full(12, 20.0)

    def run() -> None:
        for _ in range(ticks):
            ctl.tick(x, v, x, v, tension, desired)

    per_tick = median_time(run, repeat) / ticks
    print("1. impedance controller, 12 cables")
    print(f"   per tick            {per_tick * 1e6:8.1f} us   (goal <= 50 us)")


def run_values(ticks: int, seed: int = 2) -> tuple[np.ndarray, np.ndarray]:
    """(ticks, fields, 12) random walks and (ticks, 3) scalars: time, compute, late."""
    rng = np.random.default_rng(seed)
    cables = 20.0 * rng.normal(size=(1, len(TICK_CABLE_FIELDS), 12)) + np.cumsum(
        rng.normal(0.0, 0.05, size=(ticks, len(TICK_CABLE_FIELDS), 12)), axis=0)
    scalars = np.column_stack([np.arange(ticks) * 1e-3, rng.uniform(20.0, 40.0, ticks),
                               rng.exponential(2.0, ticks)])
    return cables, scalars


def _before(cables: np.ndarray, scalars: np.ndarray) -> int:
    """What the writer process did until now (its ``_write`` and mcap's Writer); the size."""
    from mcap.writer import CompressionType, Writer

    stream = io.BytesIO()
    mcap = Writer(stream, compression=CompressionType.ZSTD)
    mcap.start(profile="", library="bench")
    channel = mcap.register_channel("/cdmtool/tick", "json",
                                    mcap.register_schema("tick", "jsonschema", b"{}"))
    for start in range(0, len(scalars), BLOCK_TICKS):
        block_c = cables[start:start + BLOCK_TICKS].tolist()
        block_s = scalars[start:start + BLOCK_TICKS].tolist()
        for row in range(len(block_s)):
            message = dict(zip(TICK_SCALAR_FIELDS, block_s[row]))
            message.update(zip(TICK_CABLE_FIELDS, block_c[row]))
            t = 10**18 + round(block_s[row][0] * 1e9)
            mcap.add_message(channel, t, orjson.dumps(message), t, start + row)
    mcap.finish()
    return len(stream.getvalue())


def _now(cables: np.ndarray, scalars: np.ndarray, level: int) -> int:
    stream = io.BytesIO()
    mcap = mcap_records.McapFile(stream, level)
    mcap.start(profile="", library="bench")
    channels = runlog_messages.RunLogChannels(mcap, cables.shape[2], 10**18)
    encoder = runlog_messages.TickEncoder(cables.shape[2])
    for start in range(0, len(scalars), BLOCK_TICKS):
        n = len(scalars[start:start + BLOCK_TICKS])
        encoder.cables[:n] = cables[start:start + n]  # what the pipe's read does
        encoder.scalars[:n] = scalars[start:start + n]
        runlog_messages.write_ticks(mcap, channels, encoder, encoder.cables[:n],
                                    encoder.scalars[:n])
    mcap.finish()
    return len(stream.getvalue())


def bench_serialization(ticks: int, repeat: int) -> None:
    cables, scalars = run_values(ticks)
    print(f"2. the writer process's work, {ticks:,} ticks of 12 cables "
          "(in this process; medians)")
    sizes = {}
    rows = []
    for label, run in (("before: dict + orjson + Writer.add_message, zstd 3",
                        lambda: _before(cables, scalars)),
                       ("now: a block at a time, zstd 3", lambda: _now(cables, scalars, 3)),
                       ("now: a block at a time, zstd 1 (the default)",
                        lambda: _now(cables, scalars, mcap_records.ZSTD_LEVEL)),
                       ("now: a block at a time, zstd -1", lambda: _now(cables, scalars, -1))):
        sizes[label] = run()
        rows.append((label, median_time(run, repeat) / ticks))
    base = rows[0][1]
    for label, per_tick in rows:
        print(f"   {label:52s} {per_tick * 1e6:6.1f} us/tick {1 / per_tick:9.0f} ticks/s "
              f"{base / per_tick:5.1f}x  {sizes[label] / ticks:6.0f} B/tick")
    # where a tick's time goes now, each part alone in one thread
    encoder = runlog_messages.TickEncoder(cables.shape[2])
    encoder.cables[:] = cables[:BLOCK_TICKS]
    encoder.scalars[:] = scalars[:BLOCK_TICKS]
    encode_s = median_time(lambda: encoder.messages(BLOCK_TICKS), repeat * 20) / BLOCK_TICKS
    chunk = b"".join(runlog_messages.tick_messages(cables[:400], scalars[:400]))
    zstd = zstandard.ZstdCompressor(level=mcap_records.ZSTD_LEVEL)
    zstd_s = median_time(lambda: zstd.compress(chunk), repeat * 5) / 400
    print(f"   of which: CDR {encode_s * 1e6:.2f} us a tick (one copy a block), zstd "
          f"{mcap_records.ZSTD_LEVEL} {zstd_s * 1e6:.1f} us a tick (a thread of its own)")


def bench_log(ticks: int) -> None:
    cables, scalars = run_values(ticks)
    values = [{name: cables[k, i] for i, name in enumerate(TICK_CABLE_FIELDS)}
              for k in range(ticks)]
    with tempfile.TemporaryDirectory() as tmp:
        worst = 0.0
        children = resource.getrusage(resource.RUSAGE_CHILDREN)
        start = time.perf_counter()
        with RunLogWriter(Path(tmp) / "run.mcap") as log:
            for k in range(ticks):
                t = time.perf_counter()
                log.tick(scalars[k, 0], values[k], scalars[k, 1], scalars[k, 2])
                worst = max(worst, time.perf_counter() - t)
            handed = time.perf_counter() - start
        total = time.perf_counter() - start
        after = resource.getrusage(resource.RUSAGE_CHILDREN)
        size = (Path(tmp) / "run.mcap").stat().st_size
    cpu = (after.ru_utime + after.ru_stime) - (children.ru_utime + children.ru_stime)
    print(f"3. run log, {ticks:,} ticks of 12 cables ({size / 1e6:.1f} MB, "
          f"{size / ticks:.0f} B a tick)")
    print(f"   written             {ticks / total:8.0f} ticks/s (goal >= 70,000)")
    print(f"   writer process CPU  {cpu / ticks * 1e6:8.1f} us a tick (start-up included)")
    print(f"   handed over         {ticks / handed:8.0f} ticks/s, slowest hand-over "
          f"{worst * 1e3:.2f} ms")


def bench_frames(ticks: int, per_tick: int = 20) -> None:
    """1 kHz ticks with ``per_tick`` frames each (tx commands, rx feedback), as fast as the
    writer takes them."""
    cables, scalars = run_values(ticks)
    values = [{name: cables[k, i] for i, name in enumerate(TICK_CABLE_FIELDS)}
              for k in range(ticks)]
    rng = np.random.default_rng(4)
    payloads = [bytes(rng.integers(0, 256, 8, dtype=np.uint8)) for _ in range(64)]
    with tempfile.TemporaryDirectory() as tmp:
        start = time.perf_counter()
        framing = 0.0
        with RunLogWriter(Path(tmp) / "run.mcap") as log:
            for k in range(ticks):
                t = scalars[k, 0]
                log.tick(t, values[k], scalars[k, 1], scalars[k, 2])
                f0 = time.perf_counter()
                for j in range(per_tick):
                    log.frame("rx" if j >= 4 else "tx", t + j * 1e-5, j % 3, 0x200 + j % 9,
                              payloads[(k + j) % 64])
                framing += time.perf_counter() - f0
        total = time.perf_counter() - start
        size = (Path(tmp) / "run.mcap").stat().st_size
    frames = ticks * per_tick
    print(f"4. run log with raw frames, {ticks:,} ticks and {frames:,} frames "
          f"({size / 1e6:.1f} MB)")
    print(f"   written             {frames / total:8.0f} frames/s beside {ticks / total:,.0f} "
          "ticks/s (goal >= 20,000 frames/s beside 1,000 ticks/s)")
    print(f"   frame() in the loop {framing / frames * 1e6:8.2f} us a call")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="fewer ticks and repeats")
    args = parser.parse_args()
    bench_controller(2_000 if args.quick else 20_000, 3 if args.quick else 7)
    bench_serialization(2_000 if args.quick else 10_000, 3 if args.quick else 5)
    bench_log(6_000 if args.quick else 60_000)
    bench_frames(1_000 if args.quick else 10_000)


if __name__ == "__main__":
    from timing import record_results

    record_results(main)
