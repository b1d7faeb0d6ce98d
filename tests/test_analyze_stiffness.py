"""`cdmtool analyze stiffness`: K = F/ΔD (Eq. 38) between end-point trajectories of CSV files
and run logs built from known signals, and of the three logs `sim stiffness` writes against
the numbers it printed."""

from __future__ import annotations

import json

import numpy as np
import pytest
from test_analyze_logs import error_line, invoke, write_known_log

from cdmtool.analysis.trajectories import common_samples, stiffness_between
from cdmtool.errors import InputError


def trajectory_csv(path, time, sag_mm: float, settle_s: float = 1.0, wobble: float = 0.0):
    """An end point that rises 20 mm over the first second, then holds, sagging ``sag_mm``
    with a decaying ringing of ``wobble`` mm."""
    lift = 20.0 * np.clip(time, 0.0, 1.0)
    ring = wobble * np.exp(-(time - settle_s).clip(0) * 8.0) * np.sin(40.0 * time)
    z = lift - sag_mm + ring
    lines = ["time_s,x_mm,y_mm,z_mm"]
    lines += [f"{float(t)!r},400.0,0.0,{float(v)!r}" for t, v in zip(time, z)]
    path.write_text("\n".join(lines) + "\n")
    return path


def _json(result) -> dict:
    assert result.exit_code == 0, result.output
    return json.loads(result.stdout)


def test_known_sags_give_their_deflection_and_stiffness(tmp_path):
    t = np.arange(0, 3.0, 0.001)
    ref = trajectory_csv(tmp_path / "ref.csv", t, 0.0)
    a = trajectory_csv(tmp_path / "a.csv", t, 5.0, wobble=0.5)
    b = trajectory_csv(tmp_path / "b.csv", t, 2.0)
    out = _json(invoke("analyze", "stiffness", "--reference", ref, "--loaded", a, "--loaded", b,
                       "--mass-g", 100, "--json"))
    force = 0.1 * 9.81
    assert out["force_n"] == pytest.approx(force)
    first, second = out["loaded"]
    assert first["loaded"] == str(a) and second["loaded"] == str(b)
    assert first["delta_d_mm"] == pytest.approx(5.0, abs=2e-3)  # the ringing left in it
    assert second["delta_d_mm"] == pytest.approx(2.0, abs=1e-12)
    for entry, sag in ((first, 5.0), (second, 2.0)):
        assert entry["force_n"] == pytest.approx(force)
        assert entry["stiffness_n_m"] == pytest.approx(1000 * force / entry["delta_d_mm"])
        assert entry["stiffness_n_m"] == pytest.approx(1000 * force / sag, rel=1e-3)
    # the end comes within 0.1 mm of its rest 5 ms before it stops rising at 1 s (20 mm/s);
    # a ringing one a little later
    assert second["stationary_from_s"] == pytest.approx(0.996)
    assert 1.0 < first["stationary_from_s"] < 1.6


def test_a_force_in_newtons_and_g_for_a_mass(tmp_path):
    t = np.arange(0, 2.0, 0.01)
    ref = trajectory_csv(tmp_path / "ref.csv", t, 0.0)
    a = trajectory_csv(tmp_path / "a.csv", t, 4.0)
    by_force = _json(invoke("analyze", "stiffness", "--reference", ref, "--loaded", a,
                            "--force-n", 1, "--json"))
    assert by_force["loaded"][0]["stiffness_n_m"] == pytest.approx(250.0)
    by_mass = _json(invoke("analyze", "stiffness", "--reference", ref, "--loaded", a,
                           "--mass-g", 100, "--g", 10, "--json"))
    assert by_mass["loaded"][0]["stiffness_n_m"] == pytest.approx(250.0)


def test_at_takes_the_deflection_from_that_time(tmp_path):
    t = np.arange(0, 3.0, 0.01)
    ref = trajectory_csv(tmp_path / "ref.csv", t, 0.0)
    # a sag that grows linearly to 6 mm at the end: from 2 s on its mean is 5 mm
    a = tmp_path / "a.csv"
    sag = 2.0 * t
    a.write_text("time_s,x_mm,y_mm,z_mm\n" + "".join(
        f"{float(x)!r},400,0,{float(20 * min(x, 1.0) - s)!r}\n" for x, s in zip(t, sag)))
    out = _json(invoke("analyze", "stiffness", "--reference", ref, "--loaded", a,
                       "--force-n", 1, "--at", 2.0, "--json"))
    entry = out["loaded"][0]
    assert entry["stationary_from_s"] == pytest.approx(2.0)
    assert entry["delta_d_mm"] == pytest.approx(np.mean(sag[t >= 2.0 - 1e-9]))
    assert "from --at 2 s" in out["stationary"]
    # detected, it is not at rest: a clear error rather than a number
    result = invoke("analyze", "stiffness", "--reference", ref, "--loaded", a, "--force-n", 1)
    assert result.exit_code == 3 and "not at rest" in error_line(result)
    result = invoke("analyze", "stiffness", "--reference", ref, "--loaded", a, "--force-n", 1,
                    "--at", 9)
    assert result.exit_code == 3 and "outside the time" in error_line(result)


def test_trajectories_sampled_apart_are_compared_on_the_references_samples():
    t_ref = np.arange(0, 2.0, 0.01)
    t_cam = np.arange(0.005, 2.5, 0.02)
    ref = np.column_stack([t_ref, 0 * t_ref, 3.0 * t_ref])
    cam = np.column_stack([t_cam, 0 * t_cam, 3.0 * t_cam - 1.5])
    t, r, moved = common_samples(t_ref, ref, t_cam, cam)
    assert t[0] >= 0.005 and t[-1] <= 1.99 + 1e-12
    assert np.allclose(r[:, 2] - moved[:, 2], 1.5)
    with pytest.raises(InputError, match="do not overlap in time"):
        common_samples(t_ref, ref, t_cam + 10.0, cam)


def test_trajectories_that_do_not_overlap_are_refused(tmp_path):
    ref = trajectory_csv(tmp_path / "ref.csv", np.arange(0, 2.0, 0.01), 0.0)
    late = trajectory_csv(tmp_path / "late.csv", np.arange(5.0, 7.0, 0.01), 1.0)
    result = invoke("analyze", "stiffness", "--reference", ref, "--loaded", late, "--force-n", 1)
    assert result.exit_code == 3 and "do not overlap in time" in error_line(result)


def test_a_zero_force_or_mass_and_a_load_given_twice_or_not_at_all_are_refused(tmp_path):
    ref = trajectory_csv(tmp_path / "ref.csv", np.arange(0, 2.0, 0.01), 0.0)
    a = trajectory_csv(tmp_path / "a.csv", np.arange(0, 2.0, 0.01), 1.0)
    base = ("analyze", "stiffness", "--reference", ref, "--loaded", a)
    for extra, word in ((("--force-n", 0), "--force-n"), (("--mass-g", 0), "--mass-g"),
                        (("--mass-g", 100, "--g", 0), "--g"),
                        (("--mass-g", 1, "--force-n", 1), "one of them"), ((), "one of them"),
                        (("--force-n", "inf"), "--force-n"),
                        # --g is of --mass-g: with --force-n it does not apply, never ignored
                        (("--force-n", 1, "--g", 10), "--g applies to --mass-g only")):
        result = invoke(*base, *extra)
        assert result.exit_code == 3, (extra, result.output)
        assert word in error_line(result)


def test_a_load_that_lifts_the_end_has_no_stiffness(tmp_path):
    t = np.arange(0, 2.0, 0.01)
    ref = trajectory_csv(tmp_path / "ref.csv", t, 0.0)
    up = trajectory_csv(tmp_path / "up.csv", t, -1.0)
    result = invoke("analyze", "stiffness", "--reference", ref, "--loaded", up, "--force-n", 1)
    assert result.exit_code == 3 and "did not give way" in error_line(result)


def test_bad_trajectory_files_are_refused(tmp_path):
    ref = trajectory_csv(tmp_path / "ref.csv", np.arange(0, 2.0, 0.01), 0.0)
    cases = {
        "columns.csv": ("time_s,x_mm,y_mm\n0,1,2\n1,1,2\n", 3, "missing column z_mm"),
        "text.csv": ("time_s,x_mm,y_mm,z_mm\n0,1,2,a\n1,1,2,b\n", 3, "holds text"),
        "back.csv": ("time_s,x_mm,y_mm,z_mm\n0,1,2,3\n0,1,2,3\n", 3, "must increase"),
        "nan.csv": ("time_s,x_mm,y_mm,z_mm\n0,1,2,3\n1,1,nan,3\n", 3, "must be finite"),
        "one.csv": ("time_s,x_mm,y_mm,z_mm\n0,1,2,3\n", 3, "at least 2 samples"),
        "empty.csv": ("", 3, "not a CSV table"),
        "p.txt": ("x", 3, "a trajectory is a run log"),
    }
    for name, (text, code, words) in cases.items():
        (tmp_path / name).write_text(text)
        result = invoke("analyze", "stiffness", "--reference", ref, "--loaded", tmp_path / name,
                        "--force-n", 1)
        assert result.exit_code == code, (name, result.output)
        assert words in error_line(result), name
    result = invoke("analyze", "stiffness", "--reference", tmp_path / "missing.csv",
                    "--loaded", ref, "--force-n", 1)
    assert result.exit_code == 5
    noticks = write_known_log(tmp_path / "noend.mcap", end_point=lambda t: np.zeros((t.size, 3)))
    # a run log with end points is a trajectory; an empty one is refused
    empty = tmp_path / "empty.mcap"
    empty.write_bytes(b"")
    result = invoke("analyze", "stiffness", "--reference", noticks, "--loaded", empty,
                    "--force-n", 1)
    assert result.exit_code == 3 and "is empty" in error_line(result)


def test_run_logs_of_known_sags_and_the_output_folder(tmp_path):
    ref = write_known_log(tmp_path / "ref.mcap")
    loaded = write_known_log(tmp_path / "loaded.mcap", load_g=100, sag_mm=3.0)
    folder = tmp_path / "out"
    out = _json(invoke("analyze", "stiffness", "--reference", ref, "--loaded", loaded,
                       "--mass-g", 100, "-o", folder, "--json"))
    entry = out["loaded"][0]
    assert entry["delta_d_mm"] == pytest.approx(3.0, abs=1e-9)
    assert json.loads((folder / "stiffness.json").read_text()) == out
    assert (folder / "fig11.png").read_bytes()[:4] == b"\x89PNG"
    rows = (folder / "stiffness_errors.csv").read_text().splitlines()
    assert rows[0] == "loaded,time_s,error_x_mm,error_y_mm,error_z_mm"
    assert float(rows[-1].split(",")[-1]) == pytest.approx(3.0)


def test_stiffness_between_from_a_time_is_the_mean_after_it():
    t = np.linspace(0.0, 1.0, 11)
    ref = np.zeros((11, 3))
    loaded = np.zeros((11, 3))
    loaded[:, 2] = -np.arange(11.0)
    r = stiffness_between(t, ref, loaded, 2.0, from_s=0.8)
    assert r.stationary_index == 8 and r.final_error_mm == pytest.approx(9.0)
    assert r.stiffness_n_m == pytest.approx(2000.0 / 9.0)


def test_the_logs_of_sim_stiffness_give_the_numbers_it_printed(tmp_path):
    """Its end points are logged every 10 ticks: ΔD agrees to 1e-3 of itself and the start
    of the stationary state to the 10 ms between logged end points."""
    folder = tmp_path / "st"
    ran = invoke("sim", "stiffness", "-o", folder, "--json")
    sim = _json(ran)
    out = _json(invoke("analyze", "stiffness", "--reference", folder / "1-unloaded.mcap",
                       "--loaded", folder / "2-loaded.mcap", "--loaded",
                       folder / "3-impedance.mcap", "--mass-g", sim["load_g"], "--g",
                       sim["gravity_m_s2"], "--json"))
    one, two = out["loaded"]
    assert one["delta_d_mm"] == pytest.approx(sim["error_1_mm"], rel=1e-3)
    assert two["delta_d_mm"] == pytest.approx(sim["error_2_mm"], rel=1e-3)
    assert one["stiffness_n_m"] == pytest.approx(sim["stiffness_1_n_m"], rel=1e-3)
    assert two["stiffness_n_m"] == pytest.approx(sim["stiffness_2_n_m"], rel=1e-3)
    assert one["force_n"] == pytest.approx(sim["force_n"])
    latest = max(one["stationary_from_s"], two["stationary_from_s"])
    assert latest == pytest.approx(sim["stationary_from_s"], abs=0.0101)
