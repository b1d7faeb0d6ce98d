"""`cdmtool plan` end to end through click's CliRunner."""

import csv
import json
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from click.testing import CliRunner

from cdmtool.cli.main import cli

FILES = Path(__file__).parent / "files"
PROFILES = Path(__file__).parent.parent / "profiles"


def run(*args, **kw):
    result = CliRunner().invoke(cli, [str(a) for a in args], **kw)
    return result


def test_move_prints_a_table_with_every_cable():
    r = run("plan", "move", "-d", "10,-5", "-d", "0.3")
    assert r.exit_code == 0, r.output
    lines = r.stdout.splitlines()
    assert lines[0].startswith("convolution: ")
    assert [line.split()[0] for line in lines[2:5]] == ["01", "02", "03"]
    assert "ultra-long" in lines[2] and "short" in lines[4]


def test_move_json_has_the_documented_fields():
    r = run("plan", "move", "-d", "10,-5,2.5", "--compare", "ruckig,jacobian", "--json")
    assert r.exit_code == 0, r.output
    out = json.loads(r.stdout)
    assert {"duration_s", "rate_hz", "method", "cables", "comparison"} <= set(out)
    cable_fields = {"cable", "displacement_mm", "case", "duration_s", "peak_velocity_mm_s",
                    "peak_acceleration_mm_s2", "peak_jerk_mm_s3", "final_position_error_mm"}
    assert [c["cable"] for c in out["cables"]] == [1, 2, 3]
    assert all(set(c) >= cable_fields for c in out["cables"])
    assert set(out["comparison"]) == {"ruckig", "jacobian"}
    for other in out["comparison"].values():
        assert {"duration_s", "rate_hz", "method", "cables"} <= set(other)
        assert all(set(c) >= cable_fields for c in other["cables"])
    # the baseline the paper improves on: acceleration spikes
    jac = out["comparison"]["jacobian"]["cables"][0]["peak_acceleration_mm_s2"]
    assert jac > 100 * out["cables"][0]["peak_acceleration_mm_s2"]
    assert out["duration_s"] == pytest.approx(out["comparison"]["ruckig"]["duration_s"], abs=2e-3)


def test_move_json_reports_the_phase_times_of_each_cable():
    out = json.loads(run("plan", "move", "-d", "10,0.3", "--ka", "2", "--sync", "none",
                         "--json").stdout)
    for cable in out["cables"]:
        t, m = cable["phase_times_s"], cable["box_samples"]
        assert t["t0"] >= t["t_aI"] + t["t_jI"] - 1e-12  # the rectangle covers both boxes
        assert t["cruise"] == pytest.approx(t["t0"] - t["t_aI"] - t["t_jI"], abs=1e-12)
        assert m["m0"] >= m["m_aI"] + m["m_jI"]
        assert all(isinstance(v, int) for v in m.values())
        # the sampled move ends when its last box does
        assert cable["duration_s"] == pytest.approx(
            (m["m0"] + m["m_aII"] + m["m_jII"] + m["m_extra"] - 1) * 1e-3)
    ultra, short = out["cables"]
    assert ultra["phase_times_s"]["t_aII"] == pytest.approx(2 * ultra["phase_times_s"]["t_aI"])
    assert short["case"] == "short"
    assert short["phase_times_s"]["t_aI"] == pytest.approx(short["phase_times_s"]["t_jI"])


def test_options_override_the_config_which_overrides_the_defaults():
    r = run("--config", FILES / "config" / "lab.toml", "plan", "move", "-d", "20", "--json")
    out = json.loads(r.stdout)
    assert out["rate_hz"] == 500.0
    assert out["cables"][0]["peak_velocity_mm_s"] <= 4.0
    r = run("--config", FILES / "config" / "lab.toml", "plan", "move", "-d", "20", "--vmax",
            "3", "--rate", "2000", "--json")
    out = json.loads(r.stdout)
    assert out["rate_hz"] == 2000.0 and out["cables"][0]["peak_velocity_mm_s"] <= 3.0


def test_move_writes_a_profile_pandas_reads_and_its_sidecar(tmp_path):
    csv_path = tmp_path / "sub" / "move.csv"
    r = run("plan", "move", "-d", "3.5,-1.5", "--ka", "2", "--sync", "time", "-o", csv_path)
    assert r.exit_code == 0, r.output
    frame = pd.read_csv(csv_path)
    assert list(frame.columns) == ["time_s"] + [
        f"cable{c:02d}_{q}" for c in (1, 2)
        for q in ("position_mm", "velocity_mm_s", "acceleration_mm_s2", "jerk_mm_s3")]
    assert frame["cable01_position_mm"].iloc[0] == 0
    assert frame["cable01_position_mm"].iloc[-1] == pytest.approx(3.5, abs=1e-9)
    assert frame["cable02_position_mm"].iloc[-1] == pytest.approx(-1.5, abs=1e-9)
    dt = np.diff(frame["time_s"])
    assert np.allclose(dt, 1e-3)
    v = frame["cable01_velocity_mm_s"].to_numpy()
    assert abs(v.sum() * 1e-3 - 3.5) <= 1e-9 * 3.5
    meta = json.loads(csv_path.with_suffix(".json").read_text())
    assert meta["planner"] == "convolution" and meta["sync"] == "time"
    assert meta["limits"]["k_a"] == 2.0 and meta["rate_hz"] == 1000.0
    assert [c["case"] for c in meta["cables"]] == ["long", "medium"]
    assert meta["duration_s"] == pytest.approx(frame["time_s"].iloc[-2])


def test_plot_draws_every_method(tmp_path):
    fig = tmp_path / "fig5.png"
    r = run("plan", "move", "-d", "10,-5", "--compare", "ruckig,jacobian", "--plot", fig)
    assert r.exit_code == 0, r.output
    assert fig.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert f"wrote {fig}" in r.stderr


def test_vibration_suppression_reports_its_cost():
    r = run("plan", "move", "-d", "8", "--suppress-hz", "4", "--json")
    sup = json.loads(r.stdout)["suppression"]
    assert sup["frequency_hz"] == 4.0 and sup["duration_cost_s"] >= 0
    assert sup["attenuation_db"] < -100


@pytest.mark.parametrize("args,code,message", [
    (["-d", "10", "--vmax", "0"], 3, "error: --vmax must be > 0 mm/s (got 0)"),
    (["-d", "10", "--amax", "-2"], 3, "error: --amax must be > 0"),
    (["-d", "10", "--jmax", "nan"], 3, "error: --jmax must be finite"),
    (["-d", "10", "--vmax", "inf"], 3, "error: --vmax must be finite"),
    (["-d", "10", "--ka", "0"], 3, "error: --ka must be > 0"),
    (["-d", "10", "--kj", "-1"], 3, "error: --kj must be > 0"),
    (["-d", "nan"], 3, "error: displacement of cable 01 must be finite"),
    (["-d", "1,inf"], 3, "error: displacement of cable 02 must be finite"),
    (["-d", "10", "--rate", "0"], 3, "error: --rate must be > 0 Hz"),
    (["-d", "10", "--rate", "4"], 3, "too low for the limits"),
    (["-d", "10", "--suppress-hz", "-1"], 3, "error: --suppress-hz must be"),
    (["-d", "1,x"], 2, "is not a comma-separated list of numbers"),
    (["-d", "1", "--compare", "magic"], 2, "'magic' is not one of"),
    (["-d", "1", "--vmx", "1"], 2, "No such option"),
    ([], 3, "give the cable displacements"),
    (["-d", "1", "-o", "profile.txt"], 3, "must end in .csv"),
    (["-d", "1", "--plot", "figure.xyz"], 3, "cannot draw figure.xyz"),
])
def test_bad_input_is_one_line_and_an_exit_code(args, code, message):
    r = run("plan", "move", *args)
    assert r.exit_code == code, r.output
    last = r.stderr.strip().splitlines()[-1]
    assert last.startswith("error: ") and message in last
    assert "Traceback" not in r.output


def test_an_unwritable_output_is_a_file_error(tmp_path):
    blocker = tmp_path / "file"
    blocker.write_text("not a folder")
    r = run("plan", "move", "-d", "1", "-o", blocker / "move.csv")
    assert r.exit_code == 5
    assert r.stderr.strip().startswith("error: cannot write")


def test_a_failed_run_loses_nothing_already_written(tmp_path):
    out = tmp_path / "move.csv"
    assert run("plan", "move", "-d", "5", "-o", out).exit_code == 0
    before = out.read_bytes()
    r = run("plan", "move", "-d", "6", "-o", out, "--plot", tmp_path / "fig.nope")
    assert r.exit_code == 3
    assert out.read_bytes() == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["move.csv", "move.json"]


def test_debug_shows_the_traceback():
    r = run("--debug", "plan", "move", "-d", "10", "--vmax", "0")
    assert r.exit_code != 0
    from cdmtool.errors import InputError

    assert isinstance(r.exception, InputError) and "--vmax" in str(r.exception)


def test_batch_writes_one_profile_per_move_and_a_summary(tmp_path):
    r = run("plan", "batch", FILES / "jobs" / "good.toml", "-o", tmp_path, "--plot")
    assert r.exit_code == 0, r.output
    names = sorted(p.name for p in tmp_path.iterdir())
    assert names == ["one-cable.csv", "one-cable.json", "one-cable.png", "summary.csv",
                     "three-cables.csv", "three-cables.json", "three-cables.png"]
    rows = list(csv.DictReader((tmp_path / "summary.csv").open()))
    assert {(r["move"], r["method"]) for r in rows} == {
        ("one-cable", "convolution"), ("three-cables", "convolution"),
        ("three-cables", "ruckig"), ("three-cables", "jacobian")}
    assert len([r for r in rows if r["move"] == "three-cables"]) == 9
    assert pd.read_csv(tmp_path / "three-cables.csv")["time_s"].diff().iloc[1] == pytest.approx(2e-3)


def test_batch_json_lists_every_move(tmp_path):
    r = run("plan", "batch", FILES / "jobs" / "good.toml", "-o", tmp_path, "--json")
    out = json.loads(r.stdout)
    assert [m["name"] for m in out["moves"]] == ["one-cable", "three-cables"]
    assert set(out["moves"][1]["comparison"]) == {"ruckig", "jacobian"}
    assert out["summary_csv"] == str(tmp_path / "summary.csv")


def test_a_bad_job_writes_nothing(tmp_path):
    r = run("plan", "batch", FILES / "jobs" / "bad_value.toml", "-o", tmp_path / "out")
    assert r.exit_code == 3
    assert "move 2 ('negative-jerk'): j_max must be > 0" in r.stderr
    assert not (tmp_path / "out").exists()


@pytest.mark.parametrize("name,code", [("unknown_key.toml", 3), ("not_toml.toml", 3),
                                       ("missing.toml", 5)])
def test_bad_job_files(name, code, tmp_path):
    r = run("plan", "batch", FILES / "jobs" / name, "-o", tmp_path)
    assert r.exit_code == code
    assert r.stderr.strip().splitlines()[-1].startswith("error: ")


def test_many_moves_show_a_progress_bar(tmp_path):
    job = tmp_path / "many.toml"
    job.write_text("".join(f'[[move]]\nname = "m{i}"\ndisplacements = [{i + 1}.0]\n'
                           for i in range(12)))
    r = run("plan", "batch", job, "-o", tmp_path / "out")
    assert r.exit_code == 0, r.output
    assert "planning 12 moves" in r.stderr
    assert len(list((tmp_path / "out").glob("m*.csv"))) == 12


def test_the_example_job_files_plan(tmp_path):
    """profiles/ covers all four cases, an asymmetric move and a 12-cable move."""
    cases = set()
    for job in sorted(PROFILES.glob("*.toml")):
        r = run("plan", "batch", job, "-o", tmp_path / job.stem, "--json")
        assert r.exit_code == 0, (job, r.output)
        for move in json.loads(r.stdout)["moves"]:
            cases |= {c["case"] for c in move["cables"]}
            assert all(abs(c["final_position_error_mm"]) < 1e-9 for c in move["cables"])
    assert {"ultra-long", "long", "medium", "short"} <= cases
    assert any(len(pd.read_csv(p).columns) == 1 + 12 * 4
               for p in (tmp_path / "twelve_cables").glob("*.csv"))


def test_batch_of_poses_reports_them(tmp_path):
    r = run("plan", "batch", FILES / "jobs" / "poses.toml", "-o", tmp_path, "--json")
    assert r.exit_code == 0, r.output
    moves = json.loads(r.stdout)["moves"]
    assert moves[0]["pose"]["to_joints_deg"] == pytest.approx([0, 20, 0, 0, 0, 15, 0, 0])
    assert moves[1]["pose"]["target_mm"] == [380.0, 0.0, 60.0]
    assert all(len(m["cables"]) == 12 for m in moves)
