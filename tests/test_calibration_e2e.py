"""Calibration end to end, as a lab's first run on a new arm (issue 17 §1): the "real" arm is
`cdmtool --config TRUTH.toml sim serve` (EA ×1.25 on every cable, twice the friction, one more
tick of delay, sensor offsets: a config the host does not have); the host streams the
calibration move to it with the defaults and impedance off (`stream`, over python-can's
socketcand interface), unloaded and with 100 g; `analyze calibrate` of the two logs gives an
overlay that predicts the truth's `sim statics --load-g 100` deflection within 3 %."""

from __future__ import annotations

import json
import subprocess
import warnings
from pathlib import Path

import pytest

from served import CDM, held_evidence, served
from test_calibration import OFFSETS, PULL_MM, TRUTH, toml_of

#: the host: the built-in defaults with impedance off, and configs/emulated-arm.toml's
#: timeouts (the emulated arm on a shared VM now and then misses its deadlines by tens of ms);
#: 3 s holds before and after the move (docs/calibration.md)
HOST = {"control": {"impedance": False},
        "stream": {"feedback_timeout_s": 0.2, "watchdog_s": 0.2, "settle_s": 3.0}}
#: a run the machine held up (served.held_evidence) is run again, at most ATTEMPTS runs
ATTEMPTS = 3


def _cdm(*args, cwd: Path, timeout: float = 300) -> subprocess.CompletedProcess:
    return subprocess.run(CDM + [str(a) for a in args], capture_output=True, text=True, cwd=cwd,
                          timeout=timeout, check=False)


def _served_stream(tmp: Path, load_g: float, profile: Path, log: Path
                   ) -> tuple[dict, list[str]]:
    """`stream` of ``profile`` to a `sim serve` of the truth with ``load_g`` of its own: its
    summary, and what says the machine held it up ([] if nothing did)."""
    with served(tmp / "truth.toml", "--load-g", str(load_g), cwd=tmp, timeout=120) as server:
        out = _cdm("--config", tmp / "host.toml", "stream", profile, "--interface",
                   "cdmtool_socketcand", "--host", "127.0.0.1", "--port", server.port, "-o",
                   log, "--json", cwd=tmp)
    assert out.returncode in (0, 8) and out.stdout.strip(), out.stderr
    summary = json.loads(out.stdout)
    return summary, held_evidence(summary, server.worst_tick_late_ms())


@pytest.fixture(scope="module")
def streamed(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("calibrate-e2e")
    (tmp / "truth.toml").write_text(toml_of(TRUTH))
    (tmp / "host.toml").write_text(toml_of(HOST))
    profile = tmp / "pull.csv"
    out = _cdm("plan", "move", "-d", ",".join([f"{PULL_MM:g}"] * 12), "-o", profile, cwd=tmp)
    assert out.returncode == 0, out.stderr
    logs, held_up = [], False
    for load in (0.0, 100.0):
        done = []   # the runs that ended done; a held one only if no other did
        for attempt in range(1, ATTEMPTS + 1):
            log = tmp / f"pull-{load:g}g-{attempt}.mcap"
            summary, evidence = _served_stream(tmp, load, profile, log)
            held = bool(evidence)
            if summary["stop_reason"] == "done":
                done.append((held, log))
            if not held and done:
                break
            why = f"the machine held it up ({'; '.join(evidence)})" if held else "not done"
            warnings.warn(f"calibration e2e, {load:g} g, run {attempt} of at most {ATTEMPTS}: "
                          f"{why}; stop: {summary['stop_reason']}", stacklevel=1)
        assert done, f"no run of {load:g} g ended done: {summary['stop_reason']}"
        held, log = min(done, key=lambda item: item[0])
        held_up |= held
        logs.append(log)
    overlay = tmp / "calibrated.toml"
    out = _cdm("analyze", "calibrate", *logs, "-o", overlay, "--json", cwd=tmp, timeout=1200)
    assert out.returncode == 0, out.stderr
    return json.loads(out.stdout), overlay, tmp, held_up


def _deflection(tmp: Path, config: Path | None) -> float:
    args = ([] if config is None else ["--config", config]) + [
        "sim", "statics", "--load-g", "100", "--sliders", *["0"] * 12, "--json"]
    out = _cdm(*args, cwd=tmp)
    assert out.returncode == 0, out.stderr
    return json.loads(out.stdout)["deflection_along_load_mm"]


@pytest.mark.slow
def test_the_calibrated_overlay_predicts_the_served_truth_within_3_percent(streamed):
    summary, overlay, tmp, held_up = streamed
    true = _deflection(tmp, tmp / "truth.toml")
    assert abs(_deflection(tmp, None) - true) / true > 0.15
    assert abs(_deflection(tmp, overlay) - true) / true < 0.03
    offsets = [p for p in summary["parameters"] if p["parameter"].startswith("sim.tension_o")]
    off = [p for p, truth in zip(offsets, OFFSETS)
           if not (p["identified"] and abs(p["value"] - truth) < 0.1)]
    if off and held_up:   # every run held (measured: 0.39 N for 0.5 N, hundreds of ticks
        # skipped): the sensors' offsets are read off ticks the machine did not time
        warnings.warn(f"calibration e2e: the stream was held up; offsets {off}", stacklevel=1)
        return
    assert not off, off


@pytest.mark.slow
def test_the_served_truths_friction_and_delay_are_found(streamed):
    """The drives' fit needs ticks on time (the command's delay is counted in ticks): on a
    machine that held the stream up nothing is asserted, only warned about.

    The delay: the truth's `sim.delay_ticks` is 2, and over socketcand the fit of the host's
    logs finds 2, as in process (tests/test_calibration.py): three runs on a quiet machine,
    residual 0.0167 N·m for 2 against 0.0188 for 3 and 0.0198 for 1 in one of them. A host
    whose command reaches the drives after their next period began adds a tick (`sim
    serve`'s help), so 3 is what such a host's loop had. (`sim serve` once took a tick off
    the truth's delay, and the fit found 1.) Where the delays fit within 2 % of each other
    the fit says it cannot tell and keeps the prior."""
    summary, _, _, held = streamed
    values = {p["parameter"]: p for p in summary["parameters"]}
    delay = values["sim.delay_ticks"]
    if held:   # measured: served.held_evidence
        warnings.warn(f"calibration e2e: the stream was held up; delay {delay}, friction "
                      f"{values['arm.motor.viscous_friction']}", stacklevel=1)
        pytest.skip("the machine held the stream up: its ticks do not time the drives")
    if delay["identified"]:
        assert delay["value"] in (2, 3), delay
    else:   # the fit says it cannot tell: the prior kept, and no interval claimed
        assert delay["value"] == delay["prior"] and delay["ci95_high"] is None, delay
    assert values["arm.motor.viscous_friction"]["value"] == pytest.approx(0.068, rel=0.2)
    assert values["arm.motor.coulomb_friction"]["value"] == pytest.approx(0.06, rel=0.2)
