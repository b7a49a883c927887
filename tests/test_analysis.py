"""Semi-empirical analysis (thesis §5.1): tip velocity, Lighthill mean thrust, measured
thrust and the speeds they imply, against closed forms."""

import csv
import json

import numpy as np
import pytest

from fishdrake.analysis import (analyze_run, implied_speed, lighthill_from_tip, measured_mean_thrust,
                                tip_velocity)
from fishdrake.scenario import load_scenario
from fishdrake.station import virtual_mass_from
from fishdrake.calibration_table import load_table
from fishdrake.swim_dynamics import SwimParams

A, F, M = 0.05, 0.75, 2.0  # tip amplitude [m], frequency [Hz], virtual mass [kg/m]
W = 2 * np.pi * F


@pytest.mark.parametrize("dt", [0.025, 0.01, 0.001])
def test_sinusoidal_tip_thrust_equals_the_formula(dt):
    t = np.arange(0.0, 10.0, dt)
    y = A * np.sin(W * t + 0.4)
    result = lighthill_from_tip(t, y, M, period_s=1 / F)
    # mean of (m/2) v² for v = A ω cos(ω t + φ) over whole periods: m A² ω² / 4
    assert result["thrust_n"] == pytest.approx(M * A**2 * W**2 / 4, rel=2e-3)
    assert result["periods"] == 7
    assert result["tip_amplitude_m"] == pytest.approx(A, rel=1e-3)


def test_period_found_from_the_signal_when_not_given():
    t = np.arange(0.0, 10.0, 0.01)
    result = lighthill_from_tip(t, A * np.sin(W * t), M)
    assert result["period_s"] == pytest.approx(1 / F, rel=1e-3)
    assert result["thrust_n"] == pytest.approx(M * A**2 * W**2 / 4, rel=3e-3)


def test_tip_velocity_of_a_jittered_noisy_series():
    rng = np.random.default_rng(1)
    t = np.cumsum(0.025 + rng.uniform(-0.002, 0.002, 400))  # host-timed samples jitter
    y = A * np.sin(W * t) + rng.normal(0.0, 2e-4, t.size)
    grid, _, v = tip_velocity(t, y, period_s=1 / F)
    inner = slice(10, -10)
    exact = A * W * np.cos(W * grid[inner])
    assert np.sqrt(np.mean((v[inner] - exact) ** 2)) < 0.02 * A * W


def test_speed_implied_by_a_thrust():
    params = SwimParams()
    thrust = 0.0298
    speed = implied_speed(thrust, params)
    steady = np.sqrt(2 * thrust / (997.0 * 0.09 * 0.0102))  # eq. (28), Table 3.4
    assert speed.steady_m_s == pytest.approx(steady, rel=1e-12)
    assert speed.integrated_m_s == pytest.approx(steady * np.tanh(5.0), rel=1e-6)
    # u = U tanh(t/τ), τ = (m_b − X_am)/(k U): 95 % at τ·atanh(0.95)
    tau = (1.1876 + 0.0621) / (0.5 * 997.0 * 0.09 * 0.0102 * steady)
    assert speed.time_to_95_percent_s == pytest.approx(tau * np.arctanh(0.95), rel=0.02)


def test_measured_thrust_ignores_missing_samples():
    t = np.arange(0.0, 5.0, 0.1)
    thrust = 0.02 + 0.01 * np.sin(2 * np.pi * t)
    thrust[::7] = np.nan
    mean, high, low, periods = measured_mean_thrust(t, thrust, 1.0, start_s=1.0)
    assert periods == 3  # samples end at 4.9 s: 1.0–4.0 s
    assert mean == pytest.approx(0.02, abs=2e-3)
    assert high <= 0.03 + 1e-12 and low >= 0.01 - 1e-12


def test_bad_series_are_refused():
    with pytest.raises(ValueError, match="increase strictly"):
        tip_velocity([0.0, 0.1, 0.1, 0.2, 0.3, 0.4], np.zeros(6), period_s=1.0)
    with pytest.raises(ValueError, match="no whole"):
        lighthill_from_tip(np.arange(0, 0.5, 0.01), np.sin(np.arange(0, 0.5, 0.01)), M, period_s=1.0)


def _write_run(folder, lengths, amplitude, frequency, duration=6.0, dt=0.02, ramp=1.0):
    folder.mkdir()
    names = ["joint1", "joint2", "joint3"]
    columns = (["t_s", "host_time_s", "fresh"]
               + [f"{q}_{n}_{u}" for q, u in (("desired", "rad"), ("commanded", "rad"), ("measured", "rad"),
                                              ("velocity", "rad_s"), ("current", "a")) for n in names]
               + ["thrust_n"])
    metadata = {"species": "boxfish", "ramp_s": ramp, "columns": columns,
                "drive": {"frequency_hz": [frequency] * 3},
                "rig": {"link_lengths_m": list(lengths), "fin_width_m": 0.1886,
                        "joints": [{"name": n} for n in names]}}
    (folder / "metadata.json").write_text(json.dumps(metadata))
    t = np.arange(0.0, duration, dt)
    theta3 = amplitude * np.sin(2 * np.pi * frequency * t)
    with open(folder / "samples.csv", "w", newline="") as f:
        writer = csv.writer(f)
        writer.writerow(columns)
        for k, tk in enumerate(t):
            angles = [0.0, 0.0, theta3[k]]
            writer.writerow([tk, tk, 1] + angles * 3 + [0.0] * 6 + [0.015 if k % 5 else "nan"])
    return t


def test_analyze_run_folder(tmp_path):
    lengths, amplitude, frequency = (0.10752, 0.07756, 0.06746), np.deg2rad(30), 0.5
    folder = tmp_path / "run"
    _write_run(folder, lengths, amplitude, frequency)
    # The default m is the one `fishdrake simulate` gives the shipped boxfish scenario (the
    # joint fit's C_m on the fin's width), read here through the typed scenario loader.
    m = virtual_mass_from(load_scenario(scenario_name="boxfish"))
    result = analyze_run(folder, params=SwimParams())
    assert "joint fit" in result.virtual_mass_source
    # Tip y = L3 sin θ3 with θ3 = a sin ωt: v = L3 cos θ3 · a ω cos ωt; mean of (m/2) v² over a period.
    s = np.linspace(0.0, 1.0, 200001)[:-1]
    w = 2 * np.pi * frequency
    v = lengths[2] * np.cos(amplitude * np.sin(2 * np.pi * s)) * amplitude * w * np.cos(2 * np.pi * s)
    assert result.virtual_mass_kg_m == pytest.approx(m, rel=1e-12)
    assert result.lighthill_mean_thrust_n == pytest.approx(m / 2 * np.mean(v**2), rel=5e-3)
    assert result.periods == 2 and result.start_s == 1.0
    assert result.measured_mean_thrust_n == pytest.approx(0.015, rel=1e-12)
    assert result.measured_speed.steady_m_s == pytest.approx(np.sqrt(2 * 0.015 / (997 * 0.09 * 0.0102)), rel=1e-9)
    assert result.tip_amplitude_m == pytest.approx(lengths[2] * np.sin(amplitude), rel=2e-3)


def test_analyze_refuses_a_folder_that_is_not_a_run(tmp_path):
    with pytest.raises(ValueError, match="metadata.json is missing"):
        analyze_run(tmp_path)


def test_analyze_command(tmp_path, capsys):
    from fishdrake.cli import main

    folder = tmp_path / "run"
    _write_run(folder, (0.10752, 0.07756, 0.06746), np.deg2rad(20), 0.55)
    assert main(["analyze", str(folder)]) == 0
    out = capsys.readouterr().out
    assert "Lighthill mean thrust" in out and "measured mean thrust (mN), load cell: 15.00" in out.replace("  ", "")
    assert (folder / "analysis.json").exists() and (folder / "analysis.png").exists()


# ------------------------------------------------------ emulated and faulted runs are labelled

def _write_summary(folder, status, message="", exit_code=None, emulated=None):
    """summary.json with the keys hw/run_tail.py writes (the figures are not read here)."""
    summary = {"status": status, "message": message, "samples": 300,
               "exit_code": {"completed": 0, "interrupted": 1, "refused": 2, "fault": 3, "late": 4,
                             "degraded": 4}[status] if exit_code is None else exit_code}
    if emulated is not None:
        summary["emulated"] = emulated
    (folder / "summary.json").write_text(json.dumps(summary))


def _set_metadata(folder, **changes):
    path = folder / "metadata.json"
    metadata = json.loads(path.read_text())
    metadata.update(changes)
    path.write_text(json.dumps(metadata))


PTY_RECORD = {"servo_bus": True, "load_cell": True,
              "how": "servo bus /dev/pts/3 and load cell /dev/pts/4 are pseudo-terminals"}
REAL_RECORD = {"servo_bus": False, "load_cell": False, "how": "serial devices, not pseudo-terminals"}


def _analyzed(tmp_path, capsys, metadata_changes, summary):
    from fishdrake.analysis import analysis_figure
    from fishdrake.cli import main

    folder = tmp_path / "run"
    _write_run(folder, (0.10752, 0.07756, 0.06746), np.deg2rad(20), 0.55)
    _set_metadata(folder, **metadata_changes)
    if summary is not None:
        _write_summary(folder, *summary)
    assert main(["analyze", str(folder), "--no-write"]) == 0
    rows = dict(line.split(" : ", 1) if " : " in line else line.split(": ", 1)
                for line in capsys.readouterr().out.splitlines()[1:] if ":" in line)
    rows = {key.strip(): value.strip() for key, value in rows.items()}
    figure = analysis_figure(analyze_run(folder))
    title = figure.axes[0].get_title()
    banner = figure._suptitle.get_text() if figure._suptitle is not None else ""
    return rows, title, banner


def test_a_completed_run_on_real_hardware_carries_no_warning(tmp_path, capsys):
    rows, title, banner = _analyzed(tmp_path, capsys, {"dry_run": False, "emulated": REAL_RECORD},
                                    ("completed",))
    assert rows["run made on"].startswith("real hardware")
    assert rows["run ended"] == "completed in real time"
    assert "EMULATED" not in title and banner == ""


def test_an_emulated_run_is_labelled_in_the_rows_and_on_the_plot(tmp_path, capsys):
    rows, title, banner = _analyzed(tmp_path, capsys, {"dry_run": False, "emulated": PTY_RECORD},
                                    ("completed",))
    assert rows["run made on"].startswith("EMULATED servo bus and load cell")
    assert "/dev/pts/3" in rows["run made on"] and "not a measurement" in rows["run made on"]
    assert title.startswith("[EMULATED] ")
    assert "EMULATED servo bus and load cell" in banner and "COMPLETED" not in title


@pytest.mark.parametrize("status, message, shown", [
    ("fault", "servo ID 3 (joint3) reports a hardware error: Overload Error", "FAULT, exit status 3"),
    ("interrupted", "Ctrl-C: stopped by the user", "INTERRUPTED, exit status 1"),
    ("late", "the control loop fell 1.2 s behind real time", "STOPPED LATE: fell behind real time, exit status 4"),
    ("degraded", "12 control updates ran more than 1.0 s behind real time", "DEGRADED"),
])
def test_a_run_that_did_not_complete_says_how_it_ended(tmp_path, capsys, status, message, shown):
    rows, title, banner = _analyzed(tmp_path, capsys, {"dry_run": False, "emulated": REAL_RECORD},
                                    (status, message))
    assert rows["run ended"].startswith(shown) and rows["run ended"].endswith(message)
    assert title.startswith(f"[{status.upper()}] ") and "EMULATED" not in title
    assert f"run ended: {shown}" in banner.replace("\n", " ") and message in banner.replace("\n", " ")


def test_a_run_without_a_summary_is_labelled_unfinished(tmp_path, capsys):
    rows, title, banner = _analyzed(tmp_path, capsys, {"dry_run": False, "emulated": REAL_RECORD}, None)
    assert rows["run ended"].startswith("UNKNOWN ENDING (unknown)")
    assert "no summary.json" in rows["run ended"] and "no summary.json" in banner
    assert title.startswith("[UNKNOWN] ")


def test_a_run_still_writing_is_labelled_in_progress_not_crashed(tmp_path, capsys):
    """A run folder without summary.json whose run still holds the folder's lock (what
    run_tail.py takes for the whole run) is in progress, with the holder named; once the
    holder lets go (it exited, however), the same folder reads as killed or crashed."""
    import os

    from fishdrake.analysis import run_ending_text, run_record
    from fishdrake.report import lock_output_folder

    folder = tmp_path / "run"
    _write_run(folder, (0.10752, 0.07756, 0.06746), np.deg2rad(20), 0.55)
    _set_metadata(folder, dry_run=False, emulated=REAL_RECORD)
    fd = lock_output_folder(folder, flag="run folder")
    try:
        record = run_record(folder)
        assert record["status"] == "in_progress" and f"PID {os.getpid()}" in record["message"]
        assert run_ending_text(record).startswith("IN PROGRESS") and "killed" not in run_ending_text(record)
    finally:
        os.close(fd)
    record = run_record(folder)
    assert record["status"] == "unknown" and "killed or crashed" in record["message"]


def test_older_folders_fall_back_to_the_dry_run_flag_and_the_port(tmp_path):
    from fishdrake.analysis import run_record

    folder = tmp_path / "run"
    _write_run(folder, (0.10752, 0.07756, 0.06746), np.deg2rad(20), 0.55)
    _set_metadata(folder, dry_run=True)
    assert run_record(folder)["emulated"] and "dry run" in run_record(folder)["emulation"]
    metadata = json.loads((folder / "metadata.json").read_text())
    metadata["dry_run"] = False
    metadata["rig"]["port"] = "/dev/pts/7"
    (folder / "metadata.json").write_text(json.dumps(metadata))
    assert run_record(folder)["emulated"] and "/dev/pts/7" in run_record(folder)["emulation"]
    metadata["rig"]["port"] = "/dev/ttyUSB0"
    (folder / "metadata.json").write_text(json.dumps(metadata))
    assert not run_record(folder)["emulated"]


def test_a_refused_run_is_not_analyzed(tmp_path):
    folder = tmp_path / "run"
    _write_run(folder, (0.10752, 0.07756, 0.06746), np.deg2rad(20), 0.55)
    _write_summary(folder, "refused", "cannot open load-cell port '/dev/null': not a tty; nothing moved")
    with pytest.raises(ValueError, match=r"refused before any motion \(cannot open load-cell port '/dev/null'"):
        analyze_run(folder)


def test_analyze_run_virtual_mass_given_or_the_joint_fit_for_any_species(tmp_path):
    lengths = (0.10752, 0.07756, 0.06746)
    folder = tmp_path / "run"
    _write_run(folder, lengths, np.deg2rad(30), 0.5)
    given = analyze_run(folder, virtual_mass_kg_m=1.5, params=SwimParams())
    assert (given.virtual_mass_kg_m, given.virtual_mass_source) == (1.5, "given")
    metadata = json.loads((folder / "metadata.json").read_text())
    metadata["species"] = "a fish with no shipped scenario"
    (folder / "metadata.json").write_text(json.dumps(metadata))
    # One coefficient for every species: a fish with no shipped scenario takes the joint fit's
    # C_m on eq. (21)'s πρb²/4 with the rig's fin width.
    first_principles = analyze_run(folder, params=SwimParams())
    joint = load_table()[("thesis", "material", 1.2)]["joint"]
    assert first_principles.virtual_mass_kg_m == pytest.approx(joint * np.pi * 997.0 * 0.1886**2 / 4, rel=1e-12)
    assert first_principles.virtual_mass_source.startswith("the joint fit")
    # Lighthill's mean scales with m exactly (same motion)
    assert first_principles.lighthill_mean_thrust_n / given.lighthill_mean_thrust_n == pytest.approx(
        first_principles.virtual_mass_kg_m / 1.5, rel=1e-12)
    with pytest.raises(ValueError, match="-1"):
        analyze_run(folder, virtual_mass_kg_m=-1.0)
