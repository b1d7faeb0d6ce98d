"""The dynamic stiffness experiment of Section 5.3 on the closed loop: `cdmtool sim stiffness`."""

import json
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner

from cdmtool.cli.main import cli
from cdmtool.config import Config
from cdmtool.runlog.reader import read_run_log
from cdmtool.runtime.stiffness_experiment import BEND_DEG, bend_and_return

ROOT = Path(__file__).parent.parent
README = (ROOT / "README.md").read_text(encoding="utf-8")
COMMANDS = (ROOT / "docs" / "commands.md").read_text(encoding="utf-8")
FILES = ("1-unloaded.mcap", "2-loaded.mcap", "3-impedance.mcap", "fig11.png")


def run(*args, **kw):
    return CliRunner().invoke(cli, [str(a) for a in args], **kw)


@pytest.fixture(scope="module")
def experiment(tmp_path_factory):
    """`cdmtool sim stiffness` with the defaults, once for the module (≈ 10 s)."""
    folder = tmp_path_factory.mktemp("stiffness") / "out"
    r = run("sim", "stiffness", "-o", folder)
    assert r.exit_code == 0, r.output
    return folder, r.stdout


def _figures(stdout: str) -> dict[str, list[float]]:
    rows = {}
    for line in stdout.splitlines():
        if line.startswith("error "):
            name, values = line.split("  ", 1)
            rows[name.split(" (")[0]] = [float(v) for v in values.split()]
    return rows


def test_the_defaults_reproduce_the_papers_errors_within_15_percent(experiment):
    _, stdout = experiment
    rows = _figures(stdout)
    error_1, k1, k1_paper = rows["error 1"][:3]
    error_2, k2, k2_paper = rows["error 2"][:3]
    assert k2 == pytest.approx(981.0 / error_2, rel=2e-3)
    assert error_1 == pytest.approx(16.81, rel=0.15)
    assert error_2 == pytest.approx(1.96, rel=0.15)
    # Eq. 38 with F = m·g = 0.981 N, and with the paper's F = 1 N
    assert k1 == pytest.approx(981.0 / error_1, rel=2e-3)
    assert k2_paper == pytest.approx(1000.0 / error_2, rel=2e-3)
    assert k1_paper == pytest.approx(1000.0 / error_1, rel=2e-3)
    assert "F = m·g = 0.981 N" in stdout


def test_the_docs_quote_what_the_command_prints(experiment):
    _, stdout = experiment
    section = COMMANDS.split("## `cdmtool sim stiffness`", 1)[1].split("\n## ", 1)[0]
    for line in stdout.splitlines():
        if line.startswith("error "):
            assert line in section, f"docs/commands.md does not quote {line!r}"
    # and the summary at the top of the README (its line breaks as spaces)
    rows = _figures(stdout)
    intro = f"{rows['error 1'][0]:.2f} mm without impedance, {rows['error 2'][0]:.2f} mm with it"
    for name, text in (("README", README), ("docs/commands.md", COMMANDS)):
        assert intro in " ".join(text.split()), f"{name}'s introduction does not say {intro!r}"


def test_the_three_logs_and_the_figure_are_written_and_the_load_runs_use_run_1s_tensions(
        experiment):
    folder, _ = experiment
    assert sorted(p.name for p in folder.iterdir()) == sorted(FILES)  # no temporaries left
    logs = [read_run_log(folder / name) for name in FILES[:3]]
    assert [log.metadata["load_g"] for log in logs] == ["0.0", "100.0", "100.0"]
    assert [log.metadata["impedance"] for log in logs][1:] == ["false", "true"]
    # never a tare with the load on: the loaded runs' F_d is the unloaded run's log
    assert [log.metadata["desired_tension"] for log in logs][1:] == ["log", "log"]
    assert all(log.complete for log in logs)


def test_json_gives_the_contracts_fields(tmp_path):
    r = run("sim", "stiffness", "--load-g", 50, "--move", 0, 3, 0, 0, 0, 0, 0, 0,
            "-o", tmp_path / "j", "--json")
    assert r.exit_code == 0, r.output
    out = json.loads(r.stdout)
    for key in ("error_1_mm", "error_2_mm", "stiffness_1_n_m", "stiffness_2_n_m", "force_n",
                "logs", "stationary_from_s"):
        assert key in out
    assert out["force_n"] == pytest.approx(0.4905)
    assert out["stiffness_1_n_m"] == pytest.approx(1000 * out["force_n"] / out["error_1_mm"])
    # half the load, about half the deflection; impedance control still stiffens it
    assert 6.0 < out["error_1_mm"] < 11.0 and out["error_2_mm"] < out["error_1_mm"] / 5
    assert [Path(p).name for p in out["logs"]] == list(FILES[:3])
    assert all(Path(p).is_file() for p in out["logs"])


def test_existing_results_are_never_overwritten(tmp_path):
    (tmp_path / "2-loaded.mcap").write_bytes(b"an earlier run")
    r = run("sim", "stiffness", "-o", tmp_path)
    assert r.exit_code == 5 and "2-loaded.mcap exists" in r.stderr
    assert (tmp_path / "2-loaded.mcap").read_bytes() == b"an earlier run"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["2-loaded.mcap"]


@pytest.mark.parametrize("args,message", [
    (("--load-g", 0), "--load-g must be > 0 g"),
    (("--load-g", -100), "--load-g must be > 0 g"),
    (("--load-g", "nan"), "--load-g"),
    (("--move", 0, 40, 0, 0, 0, 0, 0, 0), "joint 2"),
    (("--gravity", 0), "--gravity must be > 0"),
    (("--seed", -1), "--seed"),
])
def test_bad_input_is_refused_before_any_run(tmp_path, args, message):
    r = run("sim", "stiffness", *args, "-o", tmp_path / "x")
    assert r.exit_code == 3, r.output
    assert message in r.stderr and r.stderr.startswith("error: ")  # before any run
    assert not (tmp_path / "x").exists()


def test_the_move_bends_up_holds_and_returns_exactly_to_straight():
    profile = bend_and_return(Config(), np.radians(BEND_DEG), 0.5)
    assert np.array_equal(profile.position[0], np.zeros(12))
    assert np.allclose(profile.position[-1], 0.0, atol=1e-12)
    assert not profile.velocity[0].any() and not profile.velocity[-1].any()
    top = np.abs(profile.position).max(axis=0)
    assert top.max() > 1.0  # the cables move
    # velocity continuous: no step larger than the acceleration limit allows in one sample
    limits = Config().planner.limits
    assert np.abs(np.diff(profile.velocity, axis=0)).max() <= limits.a_max * profile.period * 1.001


def test_the_closed_loop_settles_where_the_quasi_static_calibration_says(experiment):
    # settings.py's calibration: at rest e = ΔF/K_d makes each cable k/(1 − k/K_d); the
    # statics of that arm predict the closed loop's error 2 (and the plain statics error 1)
    from cdmtool.control.design import impedance_design
    from cdmtool.control.settings import ControlSettings
    from cdmtool.model.experiments import impedance_end_stiffness, stiffening_for_deflection
    from cdmtool.model.poses import holding_slider_positions
    from cdmtool.model.statics import end_stiffness

    arm, straight = Config().arm, np.zeros(8)
    held = holding_slider_positions(arm, straight)
    plain = end_stiffness(arm, held, 100.0, q_start=straight).deflection_along_load_mm
    at_rest = impedance_end_stiffness(arm, held, impedance_design(ControlSettings(), arm).stiffness, 100.0,
                                      q_start=straight).stiffness.deflection_along_load_mm
    rows = _figures(experiment[1])
    assert rows["error 1"][0] == pytest.approx(plain, rel=0.01)
    assert rows["error 2"][0] == pytest.approx(at_rest, rel=0.03)
    assert at_rest == pytest.approx(1.854, abs=0.001) and plain == pytest.approx(16.92, abs=0.01)
    # the β that would give the paper's 1.96 mm exactly (settings.py's docstring)
    beta = stiffening_for_deflection(arm, held, 1.96, q_start=straight)
    assert beta == pytest.approx(8.115, abs=0.001)


def test_a_failure_after_the_runs_leaves_no_file_behind(tmp_path, monkeypatch):
    import cdmtool.runtime.stiffness_experiment as experiment_module
    from cdmtool.errors import InputError

    def not_at_rest(*args, **kw):
        raise InputError("the end point is not at rest at the end")

    monkeypatch.setattr(experiment_module, "stiffness_experiment", not_at_rest)
    r = run("sim", "stiffness", "--move", 0, 2, 0, 0, 0, 0, 0, 0, "-o", tmp_path / "f")
    assert r.exit_code == 6 and "not at rest" in r.stderr
    assert not (tmp_path / "f").exists()  # no logs, no temporaries, not even the folder


def test_a_load_the_arm_cannot_hold_still_is_exit_6_naming_the_run(tmp_path):
    # 300 g buckles the model's arm without impedance control (see `sim load`): a cable of
    # run 2 goes slack, which stops it as it would stop `stream` (issue 16 §4)
    r = run("sim", "stiffness", "--load-g", 300, "-o", tmp_path / "b")
    assert r.exit_code == 6, r.output
    last = r.stderr.strip().splitlines()[-1]
    assert last.startswith("error: run 2 (loaded, 300 g) stopped before its end: fault: cable ")
    assert "slack: tension" in last
    assert not (tmp_path / "b").exists()


def test_analyze_stiffness_of_its_logs_gives_its_numbers(experiment):
    """The same ΔD, K and stationary times, from the end points as the logs hold them."""
    folder, stdout = experiment
    rows = _figures(stdout)
    r = run("analyze", "stiffness", "--reference", folder / FILES[0], "--loaded",
            folder / FILES[1], "--loaded", folder / FILES[2], "--mass-g", 100, "--json")
    assert r.exit_code == 0, r.output
    loaded = json.loads(r.stdout)["loaded"]
    for entry, name in zip(loaded, ("error 1", "error 2")):
        assert round(entry["delta_d_mm"], 2) == rows[name][0]
        assert round(entry["stiffness_n_m"], 2) == rows[name][1]
        assert round(entry["stationary_from_s"], 3) == rows[name][-1]


def test_its_rests_are_settle_s_long_and_a_rest_that_cannot_be_is_refused(experiment, tmp_path):
    """--settle-s: the rests before and after the move (an arm that comes to rest later);
    the default run's are 3 s."""
    folder, _ = experiment
    default = read_run_log(folder / "1-unloaded.mcap", ())
    r = run("sim", "stiffness", "--settle-s", 4, "-o", tmp_path / "long", "--json")
    assert r.exit_code == 0, r.output
    longer = json.loads(r.stdout)
    default_s = float(default.metadata["move_end_s"]) - float(default.metadata["move_start_s"])
    assert float(default.metadata["move_start_s"]) == pytest.approx(3.0, abs=2e-3)
    assert longer["duration_s"] == pytest.approx(default_s + 2 * 4.0, abs=2e-3)
    for bad in ("0", "-1", "nan", "601"):
        r = run("sim", "stiffness", "--settle-s", bad, "-o", tmp_path / f"bad{bad}")
        assert r.exit_code == 3 and "--settle-s" in r.output, (bad, r.output)
        assert not (tmp_path / f"bad{bad}").exists()


def test_a_move_the_drives_cannot_play_is_refused_with_the_setting_to_lower(tmp_path):
    """Drives with twice the friction (4.07 mm/s at most) and the experiment's move at the
    default v_max: `sim stiffness` has no --vmax, so the error names the config's setting."""
    from test_calibration import TRUTH, toml_of

    config = tmp_path / "slow-drives.toml"
    config.write_text(toml_of({"arm": {"motor": TRUTH["arm"]["motor"]}}))
    r = run("--config", config, "sim", "stiffness", "-o", tmp_path / "out")
    assert r.exit_code == 3, r.output
    assert "beyond the motor's 4.072 mm/s" in r.stderr and "planner.limits.v_max" in r.stderr
    assert not (tmp_path / "out").exists()
