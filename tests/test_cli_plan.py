"""`cdmtool plan` end to end through click's CliRunner."""

import csv
import json
from pathlib import Path

import click
import numpy as np
import pandas as pd
import pytest
from click.testing import CliRunner
from hypothesis import given, settings, strategies as st

from cdmtool.cli.main import cli
from cdmtool.cli.options import FloatList, NameList
from cdmtool.planning.methods import METHODS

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
    # time-optimal both: ours is never slower than ruckig on the same samples, and at most a
    # few samples faster (ruckig's duration is its continuous one rounded up to whole samples)
    ruckig = out["comparison"]["ruckig"]
    assert ruckig["duration_s"] - 3e-3 <= out["duration_s"] <= ruckig["duration_s"]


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
    (["-d", "10", "--vmax", "0"], 3, "error: --vmax must be ≥ 1e-09 mm/s (got 0)"),
    (["-d", "10", "--amax", "-2"], 3, "error: --amax must be ≥ 1e-09"),
    (["-d", "10", "--jmax", "nan"], 3, "error: --jmax must be finite"),
    (["-d", "10", "--vmax", "inf"], 3, "error: --vmax must be finite"),
    (["-d", "10", "--ka", "0"], 3, "error: --ka must be ≥ 1e-09"),
    (["-d", "10", "--kj", "-1"], 3, "error: --kj must be ≥ 1e-09"),
    (["-d", "nan"], 3, "error: displacement of cable 01 must be finite"),
    (["-d", "1,inf"], 3, "error: displacement of cable 02 must be finite"),
    (["-d", "10", "--rate", "0"], 3, "error: --rate must be > 0 Hz"),
    (["-d", "10", "--rate", "4"], 3, "too low for the limits"),
    (["-d", "10", "--suppress-hz", "-1"], 3, "error: --suppress-hz must be"),
    (["-d", "1,x"], 2, "field 2 of '1,x', 'x', is not a number"),
    (["-d", "1", "--compare", "magic"], 2, "'magic' is not one of"),
    (["-d", "1", "--vmx", "1"], 2, "No such option"),
    ([], 3, "give the cable displacements"),
    (["-d", "1", "-o", "profile.txt"], 3, "must end in .csv"),
    (["-d", "1", "--plot", "figure.xyz"], 3, "figure.xyz"),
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


@pytest.mark.parametrize("args,code", [
    (["plan", "move", "-d", "10", "--vmax", "0"], 3),
    (["plan", "move", "-d", "x"], 2),
    (["--config", FILES / "config" / "bad_value.toml", "plan", "move", "-d", "1"], 4),
    (["plan", "move", "-d", "1", "--compare", "magic"], 2),
])
def test_debug_shows_the_traceback_and_keeps_the_exit_code(args, code):
    plain, debug = run(*args), run("--debug", *args)
    assert plain.exit_code == debug.exit_code == code
    assert "Traceback" not in plain.stderr and "Traceback" in debug.stderr
    assert debug.stderr.strip().splitlines()[-1] == plain.stderr.strip().splitlines()[-1]


def test_debug_after_the_command_is_a_usage_error_saying_where_it_goes():
    r = run("plan", "move", "--debug", "-d", "1")
    assert r.exit_code == 2 and "Traceback" not in r.output
    assert r.stderr.strip().splitlines()[-1] == (
        "error: No such option '--debug' (--debug goes before the command: "
        "cdmtool --debug plan move …)")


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
    assert "move 2 ('negative-jerk'): j_max must be ≥ 1e-09" in r.stderr
    assert not (tmp_path / "out").exists()


@pytest.mark.parametrize("name,code", [("unknown_key.toml", 3), ("not_toml.toml", 3),
                                       ("missing.toml", 5)])
def test_bad_job_files(name, code, tmp_path):
    r = run("plan", "batch", FILES / "jobs" / name, "-o", tmp_path)
    assert r.exit_code == code
    assert r.stderr.strip().splitlines()[-1].startswith("error: ")


@pytest.mark.parametrize("terminal", [True, False])
def test_many_moves_show_a_progress_bar_at_a_terminal_only(tmp_path, monkeypatch, terminal):
    import cdmtool.cli.common as common

    monkeypatch.setattr(common, "stderr_is_terminal", lambda: terminal)
    job = tmp_path / "many.toml"
    job.write_text("".join(f'[[move]]\nname = "m{i}"\ndisplacements = [{i + 1}.0]\n'
                           for i in range(12)))
    r = run("plan", "batch", job, "-o", tmp_path / "out")
    assert r.exit_code == 0, r.output
    assert ("planning 12 moves" in r.stderr) == terminal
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


# --- lists on the command line: numbers (or names) separated by commas, nothing else ---------

@pytest.mark.parametrize("text,message", [
    ("1 2", "'1 2' is not a number"),
    ("1 0,-3 .5", "field 1 of '1 0,-3 .5', '1 0', is not a number"),
    ("1,,2", "field 2 of '1,,2' is empty"),
    (",5", "field 1 of ',5' is empty"),
    ("5,", "field 2 of '5,' is empty"),
    ("", "field 1 of '' is empty"),
    ("1_0", "'1_0' is not a number"),
    ("0x10", "'0x10' is not a number"),
    ("\u22125", "'\u22125' is not a number (type the minus sign as '-')"),
])
def test_displacements_are_parsed_strictly(text, message):
    r = run("plan", "move", "-d", text)
    assert r.exit_code == 2, r.output
    assert message in r.stderr.strip().splitlines()[-1]


def test_spaces_around_the_numbers_are_allowed():
    out = json.loads(run("plan", "move", "-d", " 1 , -3.5 ", "-d", "2e0", "--json").stdout)
    assert [c["displacement_mm"] for c in out["cables"]] == [1.0, -3.5, 2.0]


FIELD_TEXT = st.text(alphabet="0123456789.,-+eE _\tx", max_size=16)


@settings(max_examples=300, deadline=None)
@given(FIELD_TEXT)
def test_a_number_list_fails_or_gives_exactly_the_numbers_typed(text):
    try:
        numbers = FloatList().convert(text, None, None)
    except click.BadParameter:
        return
    fields = [f.strip() for f in text.split(",")]
    assert len(numbers) == len(fields)
    for x, field in zip(numbers, fields):
        assert field and not any(c in field for c in " \t_") and x == float(field)


@settings(max_examples=200, deadline=None)
@given(st.lists(st.floats(allow_nan=False, allow_infinity=False), min_size=1, max_size=12),
       st.lists(st.sampled_from(["", " ", "  ", "\t"]), min_size=2, max_size=2))
def test_typed_numbers_come_back_exactly(values, pad):
    text = ",".join(f"{pad[0]}{x!r}{pad[1]}" for x in values)
    assert FloatList().convert(text, None, None) == tuple(values)


@settings(max_examples=300, deadline=None)
@given(st.text(alphabet="rugkijacobnv ,_-", max_size=24))
def test_a_name_list_fails_or_gives_exactly_the_names_typed(text):
    try:
        names = NameList(METHODS).convert(text, None, None)
    except click.BadParameter:
        return
    assert list(names) == [f.strip() for f in text.split(",")]
    assert all(n in METHODS for n in names)


@pytest.mark.parametrize("text,message", [
    ("ruckig jacobian", "'ruckig jacobian' is not a name"),
    ("ruckig,,jacobian", "field 2 of 'ruckig,,jacobian' is empty"),
    ("", "field 1 of '' is empty"),
])
def test_method_lists_are_parsed_strictly(text, message):
    r = run("plan", "move", "-d", "1", "--compare", text)
    assert r.exit_code == 2 and message in r.stderr


def test_repeated_compare_options_are_merged():
    r = run("plan", "move", "-d", "1", "--compare", "ruckig", "--compare", " jacobian,ruckig ",
            "--json")
    assert r.exit_code == 0, r.output
    assert list(json.loads(r.stdout)["comparison"]) == ["ruckig", "jacobian"]


# --- the arm: 12 cables, each slider within its travel -------------------------------------------

@pytest.mark.parametrize("args,message", [
    (["-d", ",".join(["1"] * 13)], "13 values given, the arm has 12 cables"),
    (["-d", ",".join(["1"] * 12), "-d", "1"], "13 values given, the arm has 12 cables"),
    (["-d", ",".join(["1"] * 100)], "100 values given, the arm has 12 cables"),
    (["-d", "0,0,26"], "displacement of cable 03 is 26 mm, beyond the slider travel ±25 mm"),
    (["-d", "-100"], "displacement of cable 01 is -100 mm, beyond the slider travel"),
    (["-d", "1e300"], "displacement of cable 01 is 1e+300 mm, beyond the slider travel"),
])
def test_moves_the_arm_cannot_make_are_refused(args, message):
    r = run("plan", "move", *args)
    assert r.exit_code == 3, r.output
    assert r.stderr.strip() == r.stderr.strip().splitlines()[0]
    assert message in r.stderr and "Traceback" not in r.output


def test_a_pose_beyond_the_travel_is_refused():
    """The model (a pose's slider positions, exit 6) or the move (its displacements, exit 3)."""
    r = run("plan", "move", "--to-joints", 0, 35, 35, 0, 0, 35, 35, 0)
    assert r.exit_code in (3, 6), r.output
    last = r.stderr.strip()
    assert last.startswith("error: ") and "\n" not in last
    assert "cable 12" in last and "beyond the slider travel ±25 mm" in last


def test_the_travel_comes_from_the_config(tmp_path):
    config = tmp_path / "arm.toml"
    config.write_text("[arm]\nslider_travel = 40.0\n")
    assert run("--config", config, "plan", "move", "-d", "30").exit_code == 0
    assert "±25 mm" in run("plan", "move", "-d", "30").stderr


# --- options that do not apply are refused, never ignored ----------------------------------------

STRAIGHT = ["0"] * 8


@pytest.mark.parametrize("args,message", [
    (["-d", "10", "--map", "kinematic"], "--map applies to a move given as a pose"),
    (["-d", "10", "--map", "static"], "--map applies to a move given as a pose"),
    (["-d", "10", "--gravity", "3"], "--gravity applies to a move given as a pose"),
    (["-d", "10", "--from-joints", *STRAIGHT], "--from-joints applies to a move given as a pose"),
    (["--to-joints", 0, 10, 0, 0, 0, 0, 0, 0, "--map", "kinematic", "--gravity", "3"],
     "--gravity applies to the static slider map only, not to --map kinematic"),
    (["-d", "1", "--method", "ruckig", "--compare", "ruckig"],
     "--compare lists ruckig, which is already the --method"),
    (["-d", "1", "--compare", "convolution"],
     "--compare lists convolution, which is already the --method"),
    (["-d", "1", "--method", "jacobian", "--amax", "3"], "--amax does not apply to the jacobian"),
    (["-d", "1", "--method", "jacobian", "--kj", "2"], "--kj does not apply to the jacobian"),
    (["-d", "1,2", "--method", "jacobian", "--sync", "time"], "--sync does not apply"),
    (["-d", "1", "--to-joints", *STRAIGHT], "give one of -d/--displacement, --to-joints"),
    (["--from-joints", *STRAIGHT], "give the cable displacements"),
])
def test_options_that_do_not_apply_are_refused(args, message):
    r = run("plan", "move", *args)
    assert r.exit_code == 3, r.output
    assert r.stderr.strip().startswith("error: ") and message in r.stderr


def test_options_that_apply_to_a_compared_method_are_taken():
    r = run("plan", "move", "-d", "1,2", "--method", "jacobian", "--compare", "ruckig",
            "--sync", "time", "--amax", "10", "--json")
    assert r.exit_code == 0, r.output
    assert json.loads(r.stdout)["comparison"]["ruckig"]["sync"] == "time"
    r = run("plan", "move", "--to-joints", 0, 10, 0, 0, 0, 0, 0, 0, "--gravity", "10", "--json")
    assert r.exit_code == 0, r.output


def test_gravity_is_named_as_its_option():
    r = run("plan", "move", "--to-joints", *STRAIGHT, "--gravity", "nan")
    assert r.exit_code == 3 and r.stderr.startswith("error: --gravity must be finite")


# --- job files can say everything the command line can -------------------------------------------

def test_every_move_option_has_a_job_file_key():
    from cdmtool.cli.plan import JOB_KEYS, OUTPUT_PARAMS, move
    from cdmtool.io.jobs import MOVE_KEYS

    params = {p.name for p in move.params}
    assert params == set(JOB_KEYS) | set(OUTPUT_PARAMS), "a plan move option without a job key"
    assert set(JOB_KEYS.values()) == set(MOVE_KEYS) - {"name"}


def test_a_job_move_plans_what_the_same_options_plan(tmp_path):
    """One move given both ways, with every job key that describes it, gives the same profile."""
    job = tmp_path / "job.toml"
    job.write_text('[[move]]\nname = "bend"\nto_joints_deg = [0, 10, 0, 0, 0, 5, 0, 0]\n'
                   'from_joints_deg = [0, 2, 0, 0, 0, 0, 0, 0]\nslider_map = "static"\n'
                   'gravity = 3.0\nv_max = 5.0\na_max = 18.0\nj_max = 150.0\nk_a = 1.5\n'
                   'k_j = 1.2\nrate_hz = 500.0\nsync = "time"\nsuppress_hz = 4.0\n'
                   'method = "convolution"\ncompare = ["ruckig"]\n')
    r = run("plan", "batch", job, "-o", tmp_path / "out", "--json")
    assert r.exit_code == 0, r.output
    from_job = json.loads(r.stdout)["moves"][0]
    r = run("plan", "move", "--to-joints", 0, 10, 0, 0, 0, 5, 0, 0, "--from-joints",
            0, 2, 0, 0, 0, 0, 0, 0, "--map", "static", "--gravity", 3, "--vmax", 5, "--amax", 18,
            "--jmax", 150, "--ka", 1.5, "--kj", 1.2, "--rate", 500, "--sync", "time",
            "--suppress-hz", 4, "--method", "convolution", "--compare", "ruckig", "--json")
    assert r.exit_code == 0, r.output
    from_cli = json.loads(r.stdout)
    for key in ("cables", "duration_s", "rate_hz", "sync", "suppression", "pose", "comparison"):
        assert from_job[key] == from_cli[key], key
    plain = json.loads(run("plan", "move", "--to-joints", 0, 10, 0, 0, 0, 5, 0, 0,
                           "--from-joints", 0, 2, 0, 0, 0, 0, 0, 0, "--json").stdout)
    assert plain["cables"][0]["displacement_mm"] != from_cli["cables"][0]["displacement_mm"]


@pytest.mark.parametrize("names,message", [
    (["summary"], "move 'summary' would write summary.csv, as the batch does"),
    (["Summary"], "move 'Summary' would write Summary.csv, as the batch does"),
    (["a", "A"], "move 'A' would write A.csv, as move 'a' does"),
    (["same", "same"], "move name 'same' is used twice"),
])
def test_batch_move_names_that_collide_write_nothing(tmp_path, names, message):
    job = tmp_path / "job.toml"
    job.write_text("".join(f'[[move]]\nname = "{n}"\ndisplacements = [1.0]\n' for n in names))
    r = run("plan", "batch", job, "-o", tmp_path / "out")
    assert r.exit_code == 3 and message in r.stderr
    assert not (tmp_path / "out").exists()


def test_a_non_converging_baseline_names_the_config_key(tmp_path):
    config = tmp_path / "c.toml"
    config.write_text("[planner.jacobian]\nmax_duration = 0.5\n")
    r = run("--config", config, "plan", "move", "-d", "3", "--method", "jacobian")
    assert r.exit_code == 3
    assert "raise planner.jacobian.max_duration" in r.stderr


@pytest.mark.parametrize("args,option", [
    (["-d", "1", "--vmax", "3", "--vmax=4"], "--vmax"),
    (["-d", "1", "--method", "ruckig", "--method", "jacobian"], "--method"),
    (["--to-point", 380, 0, 60, "--to-point", 370, 0, 60], "--to-point"),
    (["-d", "1", "-o", "a.csv", "--output", "b.csv"], "-o/--output"),
])
def test_an_option_given_twice_is_refused_not_the_last_kept(args, option):
    r = run("plan", "move", *args)
    assert r.exit_code == 2
    assert r.stderr.strip().splitlines()[-1] == f"error: {option} is given more than once (give it once)"


@pytest.mark.parametrize("args,message", [
    (["-o", ""], "needs a file name"),
    (["-o", "folder/"], "cannot write folder/:"),
    (["--plot", ""], "needs a file name"),
])
def test_output_paths_reach_the_checks_as_typed(tmp_path, args, message):
    r = run("plan", "move", "-d", "1", *args)
    assert r.exit_code == 3 and message in r.stderr


def test_a_job_path_that_is_a_folder_or_empty(tmp_path):
    r = run("plan", "batch", tmp_path, "-o", tmp_path / "out")
    assert r.exit_code == 5 and "cannot read job file" in r.stderr and "directory" in r.stderr
    r = run("plan", "batch", "", "-o", tmp_path / "out")
    assert r.exit_code == 2 and "the path is empty" in r.stderr
    assert not (tmp_path / "out").exists()


def test_a_batch_option_given_twice_is_refused(tmp_path):
    r = run("plan", "batch", FILES / "jobs" / "good.toml", "-o", tmp_path / "a", "-o",
            tmp_path / "b")
    assert r.exit_code == 2 and "-o/--output-dir is given more than once" in r.stderr
    assert list(tmp_path.iterdir()) == []


@pytest.mark.parametrize("args,message", [
    (["--amax", "1e300"], "error: --amax must be ≤ 1e+09 mm/s² (got 1e+300)"),
    (["--vmax", "1e-300"], "error: --vmax must be ≥ 1e-09 mm/s (got 1e-300)"),
    (["--ka", "1e300"], "error: --ka must be ≤ 1e+09 (got 1e+300)"),
    (["--ka", "1e9"], "use a rate of at least 1e+10 Hz"),
    (["--vmax", "1e-9", "--sync", "time"], "would have 1e+13 samples for 2 cables, about"),
])
def test_extreme_limits_are_one_readable_line_not_an_overflow(args, message):
    r = run("plan", "move", "-d", "10,5", *args)
    assert r.exit_code == 3, r.output
    last = r.stderr.strip().splitlines()[-1]
    assert message in last and len(last) < 300 and "Warning" not in r.stderr


def test_the_sidecar_holds_the_main_summary_and_the_pose_not_the_comparison(tmp_path):
    r = run("plan", "move", "--to-joints", 0, 8, 0, 0, 0, 6, 0, 0, "--compare", "ruckig",
            "-o", tmp_path / "bend.csv", "--json")
    assert r.exit_code == 0, r.output
    printed = json.loads(r.stdout)
    sidecar = json.loads((tmp_path / "bend.json").read_text())
    assert "comparison" not in sidecar and "comparison" in printed
    assert sidecar["pose"] == printed["pose"]
    assert sidecar["planner"] == "convolution" and sidecar["cables"] == printed["cables"]


def test_the_jacobian_baseline_spikes_as_the_readme_says():
    """README: its velocity jumps at the start and its acceleration spikes (6000 mm/s² at
    1 kHz with the defaults): v_max reached in one sample."""
    out = json.loads(run("plan", "move", "-d", "10", "--method", "jacobian", "--json").stdout)
    assert out["cables"][0]["peak_acceleration_mm_s2"] == pytest.approx(6000.0, rel=1e-9)
    assert out["cables"][0]["peak_velocity_mm_s"] == pytest.approx(6.0, rel=1e-12)


@pytest.mark.parametrize("args,code,message", [
    (["-o", "."], 3, "needs a file name"),
    (["--plot", "."], 3, "needs a file name"),
    (["-o", "{tmp}"], 3, "must end in .csv or .parquet"),
    (["-o", "{tmp}/d.csv"], 5, "cannot write"),
])
def test_an_output_that_is_a_folder_is_our_error_not_clicks(tmp_path, args, code, message):
    (tmp_path / "d.csv").mkdir()
    r = run("plan", "move", "-d", "1", *[a.format(tmp=tmp_path) for a in args])
    assert r.exit_code == code, r.output
    assert message in r.stderr.strip().splitlines()[-1]


def test_a_move_faster_than_the_motor_is_refused_at_plan_time_from_the_one_speed_limit(tmp_path):
    """`plan move -d 20 --vmax 9` used to write a profile that `sim run` and `stream` refuse
    (8.30 mm/s against the motor's 8.285): the planner now checks the same limit
    (model.parameters.motor_speed_limit) and writes nothing; a short move whose peak stays
    below the motor's speed plans with the same --vmax."""
    from cdmtool.config import Config
    from cdmtool.io.profiles import read_profile
    from cdmtool.model.parameters import motor_speed_limit

    limit = motor_speed_limit(Config().arm.motor)
    out = tmp_path / "fast.csv"
    r = run("plan", "move", "-d", "20", "--vmax", "9", "-o", out)
    assert r.exit_code == 3, r.output
    assert r.stderr.startswith("error: cable 01 would move at ")
    assert f"beyond the motor's {limit:.4g} mm/s" in r.stderr and "--vmax" in r.stderr
    assert "Traceback" not in r.output and not out.exists()
    # the same limit in a job file's move, named
    job = tmp_path / "job.toml"
    job.write_text('[[move]]\nname = "fast"\ndisplacements = [20.0]\nv_max = 9.0\n')
    r = run("plan", "batch", job, "-o", tmp_path / "batch")
    assert r.exit_code == 3 and "move 'fast'" in r.stderr and "beyond the motor's" in r.stderr
    # just below the motor's speed: written, and `sim run`'s reader takes it
    ok = tmp_path / "ok.csv"
    r = run("plan", "move", "-d", "20", "--vmax", f"{limit - 0.01:.3f}", "-o", ok)
    assert r.exit_code == 0, r.output
    read_profile(ok, Config().arm)
    r = run("plan", "move", "-d", "0.5", "--vmax", "9")   # too short to reach 8.29 mm/s
    assert r.exit_code == 0, r.output
