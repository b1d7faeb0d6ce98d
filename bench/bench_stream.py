"""CAN: the C610 codec against cantools, and `cdmtool stream` against the emulated arm.

    .venv/bin/python bench/bench_stream.py [--seconds 60] [--codec-only]

1. Codec: the same 100,000 feedback frames decoded and 100,000 command frames encoded by
   ``cdmtool.drives.c610`` (struct) and by cantools on the shipped DBC; frames/s and the ratio
   (goal ≥ 10×).
2. A run of ``--seconds`` at 1 kHz (default 60) against ``cdmtool sim serve`` in another
   process, over python-can's socketcand interface: the tick compute time (median, p99; goal
   p99 ≤ 250 µs), deadline misses (goal ≤ 0.1 %) and lost frames (goal 0), as the stream's
   JSON summary reports them; and the same run on the in-process emulated arm (``--sim``).
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import cantools
import numpy as np
from timing import median_time

from cdmtool.drives import c610

ROOT = Path(__file__).resolve().parent.parent
CDM = [sys.executable, "-m", "cdmtool.cli.main"]


def codec() -> None:
    db = cantools.database.load_file(str(c610.C610_DBC))
    rng = np.random.default_rng(0)
    n = 100_000
    angles = rng.integers(0, 8192, n)
    rpms = rng.integers(-18000, 18000, n)
    currents = rng.integers(-10000, 10000, n)
    frames = [c610.encode_feedback(a, r, i) for a, r, i in zip(angles, rpms, currents)]
    esc = [int(e) for e in rng.integers(1, 9, n)]
    feedback = {e: db.get_message_by_frame_id(0x200 + e) for e in range(1, 9)}
    command = db.get_message_by_frame_id(0x200)
    counts = rng.integers(-10000, 10000, (n, 4)).tolist()
    amps = [{f"ESC{k + 1}_Current": c[k] / 1000 for k in range(4)} for c in counts]

    ours_dec = median_time(lambda: [c610.unpack_feedback(f) for f in frames], 3)
    theirs_dec = median_time(lambda: [feedback[e].decode(f) for e, f in zip(esc, frames)], 1)
    ours_enc = median_time(lambda: [c610.encode_command(c) for c in counts], 3)
    theirs_enc = median_time(lambda: [command.encode(a) for a in amps], 1)
    print(f"C610 codec, {n:,} frames each (goal >= 10x)")
    print(f"   {'':24s} {'cdmtool':>14s} {'cantools':>14s} {'ratio':>7s}")
    for label, ours, theirs in (("decode feedback", ours_dec, theirs_dec),
                                ("encode command", ours_enc, theirs_enc)):
        print(f"   {label:24s} {n / ours / 1e6:10.2f} M/s {n / theirs / 1e6:10.3f} M/s "
              f"{theirs / ours:6.1f}x")


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _stream(args: list[str]) -> dict:
    out = subprocess.run(CDM + ["stream", *args, "--json"], capture_output=True, text=True,
                         cwd=ROOT, check=False)
    if out.returncode != 0:
        raise SystemExit(f"stream failed ({out.returncode}): {out.stderr.strip()}")
    return json.loads(out.stdout)


def runs(seconds: float) -> None:
    with tempfile.TemporaryDirectory() as tmp:
        d = 2.0 * seconds / 60.0
        profile = Path(tmp) / "move.csv"
        subprocess.run(CDM + ["plan", "move", "-d", ",".join(f"{x:g}" for x in
                                                          (d, -d / 2, -d / 2) * 4),
                              "--vmax", f"{max(d / seconds, 0.01):g}", "-o", str(profile)],
                       check=True, capture_output=True, cwd=ROOT)
        port = _free_port()
        server = subprocess.Popen(CDM + ["sim", "serve", "--port", str(port)], cwd=ROOT,
                                  stderr=subprocess.PIPE, text=True)
        try:
            time.sleep(2.0)
            remote = _stream([str(profile), "--interface", "socketcand", "--host", "127.0.0.1",
                              "--port", str(port), "-o", str(Path(tmp) / "remote.mcap")])
        finally:
            server.send_signal(signal.SIGINT)
            server.wait(10)
        local = _stream([str(profile), "--sim", "-o", str(Path(tmp) / "local.mcap")])
    print(f"stream, 12 motors at 1 kHz, {seconds:g} s move (+ tare and settle), "
          f"{os.cpu_count()} cores")
    print(f"   {'':34s} {'ticks':>7s} {'median':>8s} {'p99':>8s} {'worst':>8s} "
          f"{'misses':>8s} {'lost':>6s}")
    for label, s in (("sim serve in another process", remote), ("in-process (--sim)", local)):
        misses = 100.0 * s["deadline_misses"] / max(s["ticks"], 1)
        print(f"   {label:34s} {s['ticks']:7d} {s['compute_us_median']:6.0f}us "
              f"{s['compute_us_p99']:6.0f}us {s['compute_us_worst']:6.0f}us {misses:7.2f}% "
              f"{s['lost_frames']:6d}")
    print("   goals: p99 <= 250 us, deadline misses <= 0.1 %, lost frames 0")


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--seconds", type=float, default=60.0)
    parser.add_argument("--codec-only", action="store_true")
    args = parser.parse_args()
    codec()
    if not args.codec_only:
        runs(args.seconds)


if __name__ == "__main__":
    main()
