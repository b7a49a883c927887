"""hw/run_tail.py end to end: a dry run against the emulators (real dynamixel_sdk on a
pty), each injected fault's documented reaction with the log intact up to the fault,
Ctrl-C, and bad configuration refused before any motion."""

import _thread
import csv
import importlib.util
import json
import pathlib
import threading
import time

import numpy as np
import pytest

from fishdrake.hardware.rig import save_rig

from hw_support import ServoBusEmulator, make_rig, run_into

REPO = pathlib.Path(__file__).resolve().parents[1]
spec = importlib.util.spec_from_file_location("run_tail", REPO / "hw" / "run_tail.py")
run_tail = importlib.util.module_from_spec(spec)
spec.loader.exec_module(run_tail)

PERIOD = 0.01
DRY_TOLERANCE_S = run_tail.dry_run.DRY_RUN_REALTIME_TOLERANCE_S  # a dry run's lateness tolerance


@pytest.fixture
def rig_file(tmp_path):
    def make(**changes):
        path = tmp_path / f"rig{len(list(tmp_path.glob('rig*.yaml')))}.yaml"
        rig = make_rig("/dev/null-not-used", control_period_s=PERIOD, **changes)
        rig.load_cell.port = ""
        save_rig(rig, path)
        return path
    return make


def _run(tmp_path, rig, *extra):
    return run_into(run_tail, tmp_path, rig, *extra)


def _read_run(folder):
    metadata = json.loads((folder / "metadata.json").read_text())
    with open(folder / "samples.csv", newline="") as f:
        rows = list(csv.reader(f))
    summary = json.loads((folder / "summary.json").read_text())
    return metadata, rows, summary


def _completion(rows, tolerance_s=DRY_TOLERANCE_S):
    """(status, exit code) the run must report: 'degraded' (4) exactly when a logged
    update ran more than the tolerance behind real time (rig: realtime_action flag)."""
    late = any(float(r[2]) > tolerance_s for r in rows[1:])
    return ("degraded", 4) if late else ("completed", 0)


def _check_rows_complete(metadata, rows, upto_s):
    header, body = rows[0], rows[1:]
    assert header == metadata["columns"]
    assert len(header) == 4 + 5 * 3 + 4  # ... supply_voltage_v, thrust_n, cell_age_s, flags
    times = [float(r[0]) for r in body]
    assert all(len(r) == len(header) for r in body)  # no partial row
    assert all(b > a for a, b in zip(times, times[1:]))
    # one row per period from t = 0 up to the end (or the fault)
    assert times[0] == 0.0
    assert len(body) == pytest.approx(upto_s / PERIOD, abs=3)
    return body


def test_a_rig_run_holds_its_folders_lock_until_it_ends(tmp_path, rig_file, monkeypatch):
    """The run folder's lock is held while samples are written (``analyze`` then says "in
    progress") and released when the run ends."""
    from fishdrake.report import folder_lock_holder

    seen = []
    original = run_tail.rig_run.SampleLog.__call__

    def spy(log, s):
        if not seen:
            seen.append(folder_lock_holder(log.path.parent))
        return original(log, s)

    monkeypatch.setattr(run_tail.rig_run.SampleLog, "__call__", spy)
    code, folders = _run(tmp_path, rig_file(), "--dry-run", "--duration", "0.5")
    assert code == 0 and len(folders) == 1
    assert seen and seen[0] is not None and "PID" in seen[0]
    assert folder_lock_holder(folders[0]) is None


def test_dry_run_produces_a_complete_log(tmp_path, rig_file, capsys):
    code, folders = _run(tmp_path, rig_file(), "--dry-run", "--duration", "2.5")
    assert len(folders) == 1
    metadata, rows, summary = _read_run(folders[0])
    assert (summary["status"], code) == _completion(rows)
    body = _check_rows_complete(metadata, rows, 2.5)
    assert metadata["species"] == "trevally" and metadata["dry_run"] is True
    assert all(r[3] == "1" for r in body)  # every cycle read fresh measurements
    assert summary["samples"] == len(body)
    assert summary["realtime"]["tolerance_s"] == DRY_TOLERANCE_S
    assert summary["realtime"]["updates_past_tolerance"] == sum(float(r[2]) > DRY_TOLERANCE_S for r in body)
    # The emulated cell reads the reactive thrust (m/2)·v_tip² ≥ 0 plus noise of 20 counts
    # at 2.2e5 counts/N; how far the tail moves depends on the CPU the emulated servos
    # got, so: never significantly negative, and positive once the tip really moved.
    noise_n = 20 / 2.2e5
    assert summary["measured_mean_thrust_n"] > -5 * noise_n
    if summary["lighthill_mean_thrust_n"] > 10 * noise_n:
        assert summary["measured_mean_thrust_n"] > 0
    assert set(summary["tracking_error"]) == {"joint1", "joint2", "joint3"}
    if max(float(r[2]) for r in body) <= 1.0:  # tracking means something only in real time
        assert summary["tracking_error"]["joint3"]["rms_deg"] < 10.0
    if summary["status"] != "completed":  # degraded (checked against the logged lateness above)
        assert summary["realtime"]["updates_past_tolerance"] > 0 and "behind real time" in summary["message"]
    # Issue 30: each cycle's read brings the supply's voltage, which sags below the
    # emulated 12 V bench supply under the servos' draw (0.2 Ω; never below 11 V here),
    # and the summary has the electrical input measured beside the simulated one.
    voltage = np.array([float(r[metadata["columns"].index("supply_voltage_v")]) for r in body])
    assert np.all((voltage > 11.0) & (voltage <= 12.0)) and voltage.min() < 12.0
    energy = summary["energy"]
    standby = 3 * 0.040 * energy["mean_supply_voltage_v"]
    assert energy["measured_standby_power_w"] == pytest.approx(standby, rel=0.01)
    assert energy["measured_power_w"] == pytest.approx(sum(energy[f"measured_{k}_power_w"] for k in (
        "copper", "friction", "standby", "mechanical")), rel=1e-9)
    assert energy["simulated"]["electrical_power_w"] > energy["simulated"]["standby_power_w"] > 1.4
    assert "torque off on servos [1, 2, 3]" in capsys.readouterr().out


@pytest.mark.parametrize("fault", ["drop:2@1.2", "drop@1.2", "corrupt@1.2", "late:2@1.2", "late@1.2"])
def test_transient_faults_are_retried_and_the_run_completes(tmp_path, rig_file, fault):
    code, folders = _run(tmp_path, rig_file(), "--dry-run", "--duration", "1.6", "--inject", fault)
    metadata, rows, summary = _read_run(folders[0])
    body = _check_rows_complete(metadata, rows, 1.6)
    assert (summary["status"], code) == _completion(rows)
    assert all(r[3] == "1" for r in body)  # retried within the cycle: no stale sample


@pytest.mark.parametrize("fault,named,acknowledged", [
    # a shut-down servo still answers, so all three acknowledge torque off
    *[(f"hwerror:{i}@1.2", rf"servo ID {i} \(joint{i}\) reports a hardware error: Overload Error", [1, 2, 3])
      for i in (1, 2, 3)],
    *[(f"silent:{i}@1.2", rf"not answering: servo ID {i} \(joint{i}\)(;|$)", sorted({1, 2, 3} - {i}))
      for i in (1, 2, 3)],
    ("vanish@1.2", r"failed during", []),
])
def test_fatal_faults_stop_with_torque_off_and_log_intact(tmp_path, rig_file, capsys, fault, named, acknowledged):
    code, folders = _run(tmp_path, rig_file(), "--dry-run", "--duration", "3", "--inject", fault)
    assert code == 3
    metadata, rows, summary = _read_run(folders[0])
    assert summary["status"] == "fault"
    # The log runs up to the fault (injected 1.2 s of wall time after the first update;
    # the last good update began at most one cycle before it) and stops after it.
    host_span = float(rows[-1][1]) - float(rows[1][1])
    assert 1.2 - 1.0 < host_span < 1.2 + 30.0
    _check_rows_complete(metadata, rows, float(rows[-1][0]) + PERIOD)
    import re
    assert re.search(named, summary["message"])
    err = capsys.readouterr().err
    assert re.search(named, err)
    # torque went on at start-up, so a servo whose torque-off went unanswered may still hold it
    assert summary["torque_off"] == {"acknowledged_by": acknowledged, "all_acknowledged": acknowledged == [1, 2, 3],
                                     "states": {str(j): "off" if j in acknowledged else "may be on" for j in (1, 2, 3)}}
    if acknowledged == [1, 2, 3]:
        assert "torque off (acknowledged by servos [1, 2, 3]), port released" in err
    else:  # never claimed: the operator is told which servos and what to do
        missing = sorted({1, 2, 3} - set(acknowledged))
        named = ", ".join(f"servo ID {j} (joint{j})" for j in missing)
        assert f"torque-off NOT acknowledged by {named} after torque on: their torque may still be on" in err
        assert "switch off the servo power" in err
        assert "torque off (" not in err


def _rows_logged(out):
    for samples in out.glob("*/samples.csv"):
        return samples.read_text().count("\n") - 1
    return 0


def test_ctrl_c_stops_cleanly_and_keeps_the_log(tmp_path, rig_file, capsys):
    done = threading.Event()

    def ctrl_c_after_50_rows():  # synchronised on the log, not on the clock
        deadline = time.monotonic() + 120.0
        while not done.is_set() and time.monotonic() < deadline:
            if _rows_logged(tmp_path / "runs") >= 50:
                _thread.interrupt_main()
                return
            time.sleep(0.01)

    watcher = threading.Thread(target=ctrl_c_after_50_rows, daemon=True)
    watcher.start()
    try:
        code, folders = _run(tmp_path, rig_file(), "--dry-run", "--duration", "60")
    finally:
        done.set()
    assert code == 1
    metadata, rows, summary = _read_run(folders[0])
    assert summary["status"] == "interrupted" and summary["message"] == "Ctrl-C: stopped by the user"
    assert float(rows[-1][0]) >= 0.49 and len(rows) - 1 >= 50
    _check_rows_complete(metadata, rows, float(rows[-1][0]) + PERIOD)
    assert "torque off on servos [1, 2, 3]" in capsys.readouterr().out


def _refused(tmp_path, capsys, code, folders, pattern):
    import re
    assert code == 2
    assert folders == []  # nothing started, no run folder
    err = capsys.readouterr().err
    assert "refused before any motion" in err and re.search(pattern, err), err


def test_unknown_species_refused(tmp_path, rig_file, capsys):
    out = tmp_path / "runs"
    code = run_tail.main(["--species", "shark", "--rig", str(rig_file()), "--out", str(out), "--dry-run"])
    _refused(tmp_path, capsys, code, [], r"unknown species 'shark'; choose one of trevally, butterfish, boxfish")
    assert not out.exists()


def test_unsupported_baud_refused(tmp_path, rig_file, capsys):
    code, folders = _run(tmp_path, rig_file(baud=28800), "--dry-run")
    _refused(tmp_path, capsys, code, folders, r"baud rate 28800 .*9600, 57600, 115200, 1000000")


def test_joint_limits_exceeded_refused(tmp_path, rig_file, capsys):
    rig = make_rig("/dev/x", control_period_s=PERIOD)
    rig.joints[2].upper_limit_rad = 0.5  # trevally drives joint 3 to ±39° = ±0.68 rad
    rig.load_cell.port = ""
    path = tmp_path / "limits.yaml"
    save_rig(rig, path)
    code, folders = _run(tmp_path, path, "--dry-run")
    _refused(tmp_path, capsys, code, folders,
             r"joint 'joint3' \(ID 3\) would move over \[-0\.68\d+, 0\.68\d+\] rad, outside its limits "
             r"\[-1\.0472, 0\.5000\]")


def test_servo_speed_exceeded_refused(tmp_path, rig_file, capsys):
    code, folders = _run(tmp_path, rig_file(max_joint_speed_rad_s=2.0), "--dry-run")
    _refused(tmp_path, capsys, code, folders, r"joint 'joint\d' \(ID \d\) would need \d\.\d+ rad/s, "
                                              r"above the servo speed limit 2\.000 rad/s")


def test_missing_servo_refused_before_motion(tmp_path, rig_file, capsys):
    with ServoBusEmulator(ids=(1, 2), baud=1_000_000) as emu:  # ID 3 is not there
        code, folders = _run(tmp_path, rig_file(), "--port", emu.device_path, "--duration", "1")
        assert all(a == 64 and d == b"\x00" for _, _, a, d in emu.writes)  # torque-off only
    assert code == 3
    metadata, rows, summary = _read_run(folders[0])
    assert len(rows) == 1  # header only: nothing moved
    assert "servo ID 3 (joint3) did not answer ping" in summary["message"]


@pytest.mark.parametrize("action,status", [("stop", "late"), ("flag", "degraded")])
def test_falling_behind_real_time_stops_or_flags_the_run(tmp_path, capsys, action, status):
    """Every reply 50 ms late (inside the reply timeout, so no fault): each 10 ms cycle
    takes over 150 ms, and the run falls behind real time past the 0.3 s tolerance."""
    with ServoBusEmulator(ids=(1, 2, 3), baud=1_000_000) as emu:
        rig = make_rig(emu.device_path, control_period_s=PERIOD, realtime_tolerance_s=0.3,
                       realtime_action=action)
        rig.load_cell.port = ""
        save_rig(rig, tmp_path / "rig.yaml")

        def slow_bus_once_moving():  # start-up at full speed; from torque on, every reply late
            deadline = time.monotonic() + 120.0
            while emu.table(3, "torque_enable") != 1 and time.monotonic() < deadline:
                time.sleep(0.001)
            emu.delay_replies(10 ** 6, 0.05)

        threading.Thread(target=slow_bus_once_moving, daemon=True).start()
        code, folders = _run(tmp_path, tmp_path / "rig.yaml", "--duration", "0.1")
        torque = [emu.table(i, "torque_enable") for i in (1, 2, 3)]
    assert torque == [0, 0, 0]
    metadata, rows, summary = _read_run(folders[0])
    assert (summary["status"], code) == (status, 4)
    lateness = [float(r[2]) for r in rows[1:]]
    assert summary["realtime"]["lateness_s"]["max"] == pytest.approx(max(lateness), abs=1e-6)
    rate = summary["realtime"]["achieved_rate_hz"]
    assert rate < 1.0 / PERIOD if len(rows) - 1 >= 2 else rate is None  # one sample has no rate
    # overruns: updates more than 1.1 periods after the previous one, as logged; every
    # update once the replies were slowed (≥ 3 × 50 ms) is one
    host = [float(r[1]) for r in rows[1:]]
    intervals = [b - a for a, b in zip(host, host[1:])]
    assert summary["realtime"]["overruns"] == sum(i > 1.1 * PERIOD for i in intervals)
    assert summary["realtime"]["overruns"] >= sum(i >= 0.15 for i in intervals)
    if action == "stop":  # stopped at the first update past the tolerance, which is not logged
        assert max(lateness) <= 0.3
        assert "fell" in summary["message"] and "behind real time" in summary["message"]
        assert float(rows[-1][0]) < 0.1 - PERIOD
    else:  # ran to the end, every update logged, the late ones counted
        assert len(rows) - 1 == pytest.approx(0.1 / PERIOD, abs=1)
        assert summary["realtime"]["updates_past_tolerance"] == sum(x > 0.3 for x in lateness) > 0
    assert summary["torque_off"]["all_acknowledged"]
