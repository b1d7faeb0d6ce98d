"""`cdmtool analyze calibrate` against a hidden truth (issue 17 §1): the "real" arm simulated with
a config the host does not have (EA ×1.25, friction ×2, one more tick of delay, sensor offsets),
the host streaming to it with the defaults and impedance off — the calibrated overlay must
predict the truth's `sim statics --load-g 100` deflection within 3 % (the defaults: ≈ 21 % off).

In process (`simulate_run` with ``plant_config``: the plant is the truth, the controller the
host) here; over `sim serve` and `stream` in tests/test_calibration_e2e.py."""

from __future__ import annotations

import dataclasses
import json
import tomllib
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner

from cdmtool.analysis.calibration import RunSignals, calibrate, find_rests
from cdmtool.cli.main import cli
from cdmtool.config import Config, build, load_config, mapping_toml
from cdmtool.planning.convolution import convolution_profile
from cdmtool.runtime.simulate import simulate_run

DEFAULT_EA = Config().arm.cable_rigidity
OFFSETS = [0.5, -0.3, 0.2, 0.0, 0.4, -0.5, 0.1, 0.3, -0.2, 0.6, -0.4, 0.2]
#: the hidden truth: every cable 25 % stiffer, twice the friction, one more tick of delay,
#: tension sensors with offsets
TRUTH = {"arm": {"cable_rigidity": DEFAULT_EA * 1.25,
                 "motor": {"viscous_friction": 0.068, "coulomb_friction": 0.06,
                           "screw_friction": 0.3}},
         "sim": {"delay_ticks": 2, "tension_offset": OFFSETS}}
#: the host: the defaults, impedance off (a lab's first run on a new arm), 3 s holds
HOST = {"control": {"impedance": False}, "stream": {"settle_s": 3.0}}
#: the calibration move: every slider pulls in 1.5 mm (docs/calibration.md)
PULL_MM = 1.5


def toml_of(values: dict) -> str:
    """A nested mapping as TOML (what the tests write as config files)."""
    return mapping_toml(values) + "\n"


def run(*args, **kw):
    return CliRunner().invoke(cli, [str(a) for a in args], **kw)


def pull_in(config: Config):
    return convolution_profile(np.full(12, PULL_MM), config.planner.limits, 1000.0, "phase", None)


def simulated_logs(folder: Path, truth: dict, loads=(0.0, 100.0), settle_s: float = 3.0):
    """The calibration run on the hidden truth, one log per load: the host's controller (the
    defaults, impedance off) against the truth's plant."""
    host, plant = build(Config, HOST), build(Config, truth)
    paths = []
    for load in loads:
        path = folder / f"pull-{load:g}g.mcap"
        out = simulate_run(pull_in(host), host, load_g=load, settle_s=settle_s, log_path=path,
                           plant_config=plant)
        assert out.stop_reason == "done"
        paths.append(path)
    return paths


def deflection(config_path: Path | None) -> float:
    args = ([] if config_path is None else ["--config", config_path]) + [
        "sim", "statics", "--load-g", "100", "--sliders", *["0"] * 12, "--json"]
    r = run(*args)
    assert r.exit_code == 0, r.output
    return json.loads(r.stdout)["deflection_along_load_mm"]


@pytest.fixture(scope="module")
def calibrated(tmp_path_factory):
    """The calibration run on the hidden truth, calibrated by the command."""
    tmp = tmp_path_factory.mktemp("calibrate")
    logs = simulated_logs(tmp, TRUTH)
    truth = tmp / "truth.toml"
    truth.write_text(toml_of(TRUTH))
    out = tmp / "calibrated.toml"
    r = run("analyze", "calibrate", *logs, "-o", out, "--plot", tmp / "calibration.png", "--json")
    assert r.exit_code == 0, r.output
    return json.loads(r.stdout), out, truth, tmp


def _parameter(summary: dict, key: str) -> dict:
    return next(p for p in summary["parameters"] if p["parameter"] == key)


@pytest.mark.slow
def test_the_overlay_predicts_the_truths_deflection_within_3_percent(calibrated):
    _, overlay, truth, _ = calibrated
    default, true = deflection(None), deflection(truth)
    predicted = deflection(overlay)
    assert abs(default - true) / true > 0.15          # what the host assumed is far off
    assert abs(predicted - true) / true < 0.03


@pytest.mark.slow
def test_the_overlay_is_a_config_that_holds_what_was_identified(calibrated):
    summary, overlay, _, tmp = calibrated
    config = load_config(overlay)        # --config takes it as it is
    assert config.arm.cable_rigidity == pytest.approx(DEFAULT_EA * 1.25, rel=0.01)
    assert config.arm.motor.viscous_friction == pytest.approx(0.068, rel=0.05)
    assert config.arm.motor.coulomb_friction == pytest.approx(0.06, rel=0.05)
    assert config.arm.motor.screw_friction == pytest.approx(0.3, rel=0.05)
    assert config.sim.delay_ticks == 2
    np.testing.assert_allclose(config.sim.tension_offset, OFFSETS, atol=0.1)
    # how well EA is known: its 95 % interval, which the impedance's margin must hold across
    ea = _parameter(summary, "EA of every cable")
    u = (ea["ci95_high"] - ea["value"]) / ea["value"]
    assert 0.0 < u < 0.1
    np.testing.assert_allclose(config.arm.cable_rigidity_rel_uncertainty, [u] * 12, rtol=1e-4)
    # only what differs from the defaults is written
    data = tomllib.loads(overlay.read_text())
    assert set(data) == {"arm", "sim"} and "link_length" not in data["arm"]
    assert summary["ea_grouping"] == "arm"
    assert (tmp / "calibration.png").stat().st_size > 10_000


@pytest.mark.slow
def test_every_identified_value_has_an_interval_that_holds_the_truth(calibrated):
    summary, _, _, _ = calibrated
    truths = {"arm.motor.viscous_friction": 0.068, "arm.motor.coulomb_friction": 0.06,
              "arm.motor.screw_friction": 0.3, "EA of every cable": DEFAULT_EA * 1.25,
              **{f"sim.tension_offset[{c}]": o for c, o in enumerate(OFFSETS)}}
    for key, value in truths.items():
        p = _parameter(summary, key)
        assert p["identified"], key
        # the interval comes from the Jacobian and the residual: it is not a tolerance
        assert p["ci95_low"] < p["value"] < p["ci95_high"]
        width = p["ci95_high"] - p["ci95_low"]
        assert abs(p["value"] - value) < max(width, 0.02 * abs(value) + 0.02), (key, p)
    assert _parameter(summary, "load of run 2")["value"] == pytest.approx(100.0, abs=3.0)
    assert _parameter(summary, "load of run 1")["value"] == pytest.approx(0.0, abs=3.0)
    residuals = summary["delay_residuals_nm"]
    assert int(np.argmin(residuals)) == 2


def test_a_run_that_excites_nothing_is_refused_not_invented(tmp_path):
    """One unloaded hold, no slider travel: its 12 tensions cannot tell EA and the load from
    12 sensor offsets, and no tick slides: nothing is identified, and the command says so
    (exit 3) and writes no overlay."""
    host = build(Config, HOST)
    profile = convolution_profile(np.full(12, 1e-9), host.planner.limits, 1000.0, "phase", None)
    log = tmp_path / "still.mcap"
    simulate_run(profile, host, settle_s=1.0, plant_config=build(Config, TRUTH), log_path=log)
    r = run("analyze", "calibrate", log, "-o", tmp_path / "cal.toml")
    assert r.exit_code == 3
    assert "identify none of EA" in r.output and "no tick where a slider slides" in r.output
    assert not (tmp_path / "cal.toml").exists()


def test_one_stiffer_module_is_told_apart_from_the_others(tmp_path):
    """EA ×1.25 on module 3 only: the fit per module finds the modules differ, and puts the
    difference on module 3."""
    scale = [1.0] * 6 + [1.25] * 3 + [1.0] * 3
    truth = {"arm": {"cable_rigidity_scale": scale}}
    host = build(Config, HOST)
    runs = []
    for load in (0.0, 100.0):
        out = simulate_run(pull_in(host), host, load_g=load, settle_s=2.0,
                           plant_config=build(Config, truth))
        runs.append(RunSignals(f"{load:g} g", out.time, out.x, out.v, out.tension, out.current))
    statics = calibrate(host.arm, runs).statics
    assert statics.grouping in ("module", "cable")
    np.testing.assert_allclose(statics.rigidity / DEFAULT_EA, scale, rtol=0.03)


def test_the_calibration_move_takes_under_a_second():
    """docs/calibration.md: the pull-in, as `plan move -d 1.5,…` plans it, is under 1 s."""
    profile = pull_in(Config())
    assert profile.n_samples / profile.rate_hz < 1.0
    np.testing.assert_allclose(profile.position[-1], PULL_MM)


def test_rests_are_the_stretches_with_every_slider_still():
    t = np.arange(1000) * 1e-3
    v = np.zeros((1000, 12))
    v[300:500, 4] = 1.0                        # one slider moves from 0.3 to 0.5 s
    x = np.cumsum(v, axis=0) * 1e-3
    tension = np.full((1000, 12), 20.0)
    rests = find_rests([RunSignals("r", t, x, v, tension, np.zeros((1000, 12)))])
    assert [(r.start_s, r.end_s) for r in rests] == [(0.0, 0.299), (0.5, 0.999)]
    assert rests[1].x[4] == pytest.approx(0.2)


def test_a_rest_whose_tensions_still_settle_is_averaged_over_its_settled_tail_or_left_out():
    """The links settle for about a second after the sliders stop: averaged from the rest's
    middle, a tension still rising biased the fit by 0.05 N, ten times the interval it
    claimed. The tail is averaged where it no longer drifts; a rest that drifts to its end is
    left out and reported."""
    rng = np.random.default_rng(3)
    t = np.arange(3000) * 1e-3
    v = np.zeros((3000, 12))
    x = np.zeros((3000, 12))
    settling = 20.0 + 2.0 * (1.0 - np.exp(-t / 0.3))        # settles within the 3 s
    tension = settling[:, None] + rng.normal(0, 0.05, (3000, 12))
    (rest,) = find_rests([RunSignals("r", t, x, v, tension, np.zeros((3000, 12)))])
    assert rest.tension.mean() == pytest.approx(22.0, abs=0.005)   # from the middle: 21.99x
    drifting = 20.0 + 0.5 * t[:, None] + rng.normal(0, 0.05, (3000, 12))   # never settles
    unsettled = []
    assert find_rests([RunSignals("r", t, x, v, drifting, np.zeros((3000, 12)))],
                      unsettled=unsettled) == []
    (r, start, end, drift), = unsettled
    assert (r, start, end) == (0, 0.0, 2.999) and drift == pytest.approx(0.375, rel=0.05)


@pytest.mark.slow
def test_the_intervals_hold_the_truth_as_95_percent_intervals_do(tmp_path):
    """On the default arm (the truth is the prior), from the calibration run with 3 s rests:
    a 95 % interval misses about 1 in 20, so nearly every one of the 15 (EA, 12 offsets, 2
    loads) holds the truth, and a miss is a near one. (Averaged from the rests' middles, 13
    of the 15 missed, by up to 0.05 N.)"""
    logs = simulated_logs(tmp_path, {})
    r = run("analyze", "calibrate", *logs, "-o", tmp_path / "cal.toml", "--json")
    assert r.exit_code == 0, r.output
    summary = json.loads(r.stdout)
    truth = {"EA of every cable": DEFAULT_EA, "load of run 1": 0.0, "load of run 2": 100.0,
             **{f"sim.tension_offset[{c}]": 0.0 for c in range(12)}}
    held = 0
    for key, value in truth.items():
        p = _parameter(summary, key)
        assert p["identified"], key
        half = (p["ci95_high"] - p["ci95_low"]) / 2
        held += p["ci95_low"] <= value <= p["ci95_high"]
        assert abs(p["value"] - value) <= 2 * half, (key, p)
    assert held >= 12, held


@pytest.mark.parametrize("args, code, message", [
    (["analyze", "calibrate", "."], 5, "it is a folder"),
    (["analyze", "calibrate", "no-such.mcap"], 5, "no such file"),
    (["analyze", "calibrate", "{log}", "-o", "out.json"], 3, "must end in .toml"),
    (["analyze", "calibrate", "{log}", "{log}"], 3, "given twice"),
    (["analyze", "calibrate", "{log}", "--gravity", "0"], 3, "gravity"),
    (["analyze", "calibrate", "{text}"], 3, "not an MCAP file"),
    (["analyze", "calibrate", "{log}", "-o", "{text_toml}"], 5, "already exists"),
])
def test_bad_input_is_one_line_and_an_exit_code(tmp_path, monkeypatch, args, code, message):
    monkeypatch.chdir(tmp_path)
    text = tmp_path / "notes.mcap"
    text.write_text("not a log")
    log = tmp_path / "log.mcap"
    log.write_bytes(b"")
    kept = tmp_path / "kept.toml"
    kept.write_text("# a lab's file\n")
    r = run(*[a.format(log=log, text=text, text_toml=kept) for a in args])
    assert kept.read_text() == "# a lab's file\n"
    assert r.exit_code == code, r.output
    assert message in r.output and "Traceback" not in r.output
    assert not (tmp_path / "out.json").exists()


def test_the_overlay_keeps_the_prior_configs_own_settings(tmp_path):
    """A lab's config with its own keys: the overlay holds them and the calibrated values,
    so that --config of the overlay alone is the lab's arm, calibrated."""
    from cdmtool.analysis.calibration import Calibration
    from cdmtool.io.calibration_files import calibrated_config, overlay_text

    prior = build(Config, {"arm": {"link_length": 90.0}, "stream": {"settle_s": 2.0}})
    empty = Calibration(None, None, ("nothing",))
    text = overlay_text(prior, calibrated_config(prior, empty), empty, ["a.mcap"])
    path = tmp_path / "o.toml"
    path.write_text(text)
    config = load_config(path)
    assert config.arm.link_length == 90.0 and config.stream.settle_s == 2.0
    assert dataclasses.replace(config, arm=prior.arm, stream=prior.stream) == \
        dataclasses.replace(Config(), arm=prior.arm, stream=prior.stream)


def test_the_delays_prior_is_the_configs_not_the_fit(calibrated):
    """The table's prior of sim.delay_ticks is the host's own (the defaults' 1 tick), not the
    delay the fit found; the value is the fit's where the runs tell it, else that prior."""
    summary, *_ = calibrated
    delay = _parameter(summary, "sim.delay_ticks")
    assert delay["prior"] == Config().sim.delay_ticks == 1
    assert delay["value"] == (2 if delay["identified"] else 1)


def test_a_stop_signal_ends_the_fit_at_its_next_equilibrium(calibrated, monkeypatch):
    """The fits take a minute on long logs: a Ctrl-C or SIGTERM is acted on inside them (the
    checkpoint between equilibria), exit 130, and neither the overlay nor its figure is
    written (they are written as one)."""
    from cdmtool import interrupts

    _, _, _, tmp = calibrated
    logs = sorted(tmp.glob("*.mcap"))
    calls = []

    def stop_soon():
        calls.append(1)
        if len(calls) > 3:
            raise interrupts.Interrupted("SIGINT")

    monkeypatch.setattr(interrupts, "check", stop_soon)
    out, figure = tmp / "stopped.toml", tmp / "stopped.png"
    r = run("analyze", "calibrate", *logs, "-o", out, "--plot", figure)
    assert r.exit_code == 130 and "interrupted by SIGINT" in r.output, r.output
    assert len(calls) == 4 and not out.exists() and not figure.exists()
