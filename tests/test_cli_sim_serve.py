"""`cdmtool sim serve` in a subprocess: python-can's socketcand client connects from this
process, gets feedback and drives a motor; Ctrl-C and SIGTERM end it with its summary and exit
130; a port in use is exit 7 before anything starts; bad values are refused with one line."""

from __future__ import annotations

import re
import signal
import socket
import subprocess
import sys
import time

import can
import pytest
from click.testing import CliRunner

from cdmtool.cli import sim_serve
from cdmtool.cli.main import cli
from cdmtool.drives import emulator, socketcand
from cdmtool.drives.c610 import decode_feedback, encode_command

LISTENING = re.compile(r"listening on 127\.0\.0\.1:(\d+) \(loopback only\): socketcand "
                       r"channels can0 \(cables 01–04\), can1 \(cables 05–08\), "
                       r"can2 \(cables 09–12\)")


def start(*args, until: str = ""):
    """`cdmtool sim serve --port 0 …` and the port it says it listens on (its lines read up to
    one that holds ``until`` too, if given)."""
    proc = subprocess.Popen([sys.executable, "-m", "cdmtool", "sim", "serve", "--port", "0",
                             *map(str, args)], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True)
    lines = []
    port = None
    for line in proc.stderr:
        lines.append(line)
        if (m := LISTENING.search(line)) is not None:
            port = int(m.group(1))
        if port is not None and until in line:
            return proc, port, lines
    proc.kill()
    raise AssertionError("no listening line: " + "".join(lines) + proc.stderr.read())


def stop(proc, sig):
    """Signal it, wait, and what it printed since the listening line (read through the same
    file objects: communicate() would skip what their buffers already hold)."""
    proc.send_signal(sig)
    proc.wait(timeout=20)
    return proc.returncode, proc.stdout.read(), proc.stderr.read()


def test_a_client_gets_feedback_drives_a_motor_and_ctrl_c_ends_it_with_its_counts():
    proc, port, lines = start("--load-g", 100)
    try:
        bus = can.Bus(interface="socketcand", host="127.0.0.1", port=port, channel="can0")
        try:
            current, end = None, time.monotonic() + 10
            while current != 1500 and time.monotonic() < end:
                bus.send(can.Message(arbitration_id=0x200, is_extended_id=False,
                                     data=encode_command([1500, 0, 0, 0])))
                msg = bus.recv(0.1)
                if msg is not None and msg.arbitration_id == 0x201:
                    current = decode_feedback(msg.arbitration_id, msg.data).current
            assert current == 1500  # the C610 reports the current the plant applies
        finally:
            bus.shutdown()
    finally:
        code, out, err = stop(proc, signal.SIGINT)
    text = "".join(lines) + err
    assert "load 100 g, on command loss keep" in text
    assert "cdmtool stream PROFILE.csv --interface socketcand --host 127.0.0.1 " \
           f"--port {port}" in text
    assert f"python -m can.logger -i socketcand -c can0 --bus-kwargs host=127.0.0.1 " \
           f"port={port}" in text
    assert code == 130, err
    # its normal end: exit 130, and no "error:"
    assert err.strip().splitlines()[-1] == "sim serve: stopped by SIGINT" and "error" not in err
    assert "Traceback" not in err
    # (a hold past the catch-up adds the periods the plant did not live: seen under make test
    # on two busy cores, "…; 8 periods past the catch-up not lived by the plant, …)")
    served = re.search(r"served [\d.]+ s: (\d+) ticks, (\d+) overruns \((\d+) deadlines "
                       r"skipped; its worst tick [\d.]+ ms late(?:; \d+ periods past the "
                       r"catch-up not lived by the plant[^)]*)?\)", out)
    assert served and int(served.group(1)) > 0, out
    sent_ticks = int(served.group(1)) - int(served.group(3))   # a skipped one sends nothing
    sent = re.search(r"emulated arm: (\d+) frames sent, (\d+) received \((\d+) commands", out)
    # 12 feedback frames a tick, and the 3 tension frames every other tick (500 Hz)
    assert sent and int(sent.group(1)) >= 13 * sent_ticks and \
        int(sent.group(3)) >= 1, out
    assert re.search(r"server: 1 clients, \d+ frames to clients, [1-9]\d* from clients", out)


def test_sigterm_ends_it_as_ctrl_c_does():
    proc, _, _ = start("--on-command-loss", "zero", "--command-timeout-ms", 5)
    code, out, err = stop(proc, signal.SIGTERM)
    assert code == 130 and err.strip().splitlines()[-1] == "sim serve: stopped by SIGTERM"
    assert out.startswith("served ") and "Traceback" not in err


def test_a_port_in_use_is_exit_7_with_one_line():
    holder = socket.socket()
    holder.bind(("127.0.0.1", 0))
    holder.listen(1)
    port = holder.getsockname()[1]
    try:
        r = subprocess.run([sys.executable, "-m", "cdmtool", "sim", "serve", "--port", str(port)],
                           check=False, capture_output=True, text=True, timeout=60)
    finally:
        holder.close()
    assert r.returncode == 7
    assert r.stderr.strip().splitlines() == [
        (f"error: port {port} on 127.0.0.1 is in use (another `cdmtool sim serve` or a "
         "socketcand daemon?): choose another port")]
    assert r.stdout == ""


@pytest.mark.parametrize("args, message", [
    (["--port", "70000"], "--port must be 0–65535 (got 70000)"),
    (["--load-g", "-1"], "--load-g"),
    (["--seed", "-2"], "--seed must be an integer ≥ 0"),
    (["--command-timeout-ms", "0"], "--command-timeout-ms must be an integer ≥ 1"),
    (["--from-joints", "0", "400", "0", "0", "0", "0", "0", "0"], "joint"),
])
def test_bad_values_are_refused_before_anything_starts(args, message):
    r = CliRunner().invoke(cli, ["sim", "serve", "--port", "0", *args] if "--port" not in args
                           else ["sim", "serve", *args])
    assert r.exit_code == 3, r.output
    assert message in r.stderr and r.stderr.count("\n") == 1


def test_a_loss_mode_outside_keep_and_zero_is_a_usage_error():
    r = CliRunner().invoke(cli, ["sim", "serve", "--on-command-loss", "hold"])
    assert r.exit_code == 2


def test_the_cli_defaults_agree_with_the_library():
    assert sim_serve.DEFAULT_PORT == socketcand.DEFAULT_PORT == 29536
    assert sim_serve.DEFAULT_COMMAND_TIMEOUT_MS == emulator.DEFAULT_COMMAND_TIMEOUT_TICKS
    assert emulator.PERIOD_S == 1e-3


def test_where_the_os_refuses_real_time_priority_it_says_so(monkeypatch):
    import os

    def refuse(*args):
        raise PermissionError(1, "Operation not permitted")

    monkeypatch.setattr(os, "sched_setscheduler", refuse)
    (line,) = sim_serve._realtime_thread(0, 5, "emulated arm")
    assert line.startswith("could not raise the emulated arm's priority to SCHED_FIFO 5 "
                           "(Operation not permitted)")


@pytest.mark.skipif(not hasattr(__import__("os"), "sched_getaffinity")
                    or len(__import__("os").sched_getaffinity(0)) < 2,
                    reason="needs two cores the process may use")
def test_started_apart_it_keeps_off_the_core_a_streams_loop_takes():
    """Its real-time threads would preempt a stream's loop on the core it spins on: every
    thread of a `sim serve` started apart runs on the other cores, and it says so."""
    import os

    cores = os.sched_getaffinity(0)
    loop_core = max(cores)
    note = f"note: sim serve keeps off core {loop_core}, which a stream's loop on this machine "
    # its notes come after the listening line: read up to this one before the signal (a SIGTERM
    # at once used to land before it was printed)
    proc, _, lines = start(until=note)
    try:
        tids = [int(t) for t in os.listdir(f"/proc/{proc.pid}/task")]
        assert len(tids) >= 3                   # the main thread, the server, the emulator
        for tid in tids:
            assert os.sched_getaffinity(tid) == cores - {loop_core}, tid
    finally:
        code, _, err = stop(proc, signal.SIGTERM)
    assert note + "takes" in "".join(lines) + err
    assert code == 130


def test_a_load_the_arm_cannot_hold_is_refused_naming_the_load():
    """Not "the cables are too stiff" from the dynamics: the statics say the load is too much
    (exit 3), before anything is served."""
    from cdmtool.cli.main import cli

    r = CliRunner().invoke(cli, ["sim", "serve", "--port", "0", "--load-g", "1e9"])
    assert r.exit_code == 3
    assert r.stderr.strip().splitlines()[-1].startswith(
        "error: --load-g 1e+09 g is more than the arm can hold in the model: ")
    assert "nothing is served" in r.stderr and "too stiff" not in r.stderr


def test_the_served_arm_has_the_configs_delay(monkeypatch, tmp_path):
    """`sim serve` gives the plant the config's sim.delay_ticks as they are: the buses add no
    period (tests/test_emulator.py), so the served arm is the one `sim run` steps."""
    plants = []

    class Built(Exception):
        pass

    def capture(plant, *args, **kwargs):
        plants.append(plant)
        raise Built

    monkeypatch.setattr(emulator, "EmulatedArm", capture)
    slow = tmp_path / "slow.toml"
    slow.write_text("[sim]\ndelay_ticks = 3\n")
    r = CliRunner().invoke(cli, ["--config", str(slow), "sim", "serve", "--port", "0"])
    assert isinstance(r.exception, Built), r.output
    (plant,) = plants
    assert plant.sim.delay_ticks == 3 and plant.pending.shape == (3, 12)


def test_its_summary_says_the_periods_its_plant_did_not_live_only_when_there_are_some():
    stats = emulator.EmulatorStats(ticks=900, overruns=2, skipped_ticks=130, worst_late_ms=131.0)
    server = socketcand.ServerStats().as_dict()
    quiet = sim_serve.summary_lines(1.0, stats.as_dict(), server)[0]
    assert quiet == ("served 1.000 s: 900 ticks, 2 overruns (130 deadlines skipped; its worst "
                     "tick 131.0 ms late)")
    stats.unlived_periods = 30
    held = sim_serve.summary_lines(1.0, stats.as_dict(), server)[0]
    assert held.endswith("its worst tick 131.0 ms late; 30 periods past the catch-up not "
                         "lived by the plant, its frames' clock behind the wall clock by them)")
