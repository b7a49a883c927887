"""The rig page's emulator flow (docs/hardware.md): ``fishdrake emulate-bus --load-cell`` in one terminal,
``hw/run_tail.py`` with the shipped ``hw/rig.yaml`` pointed at the printed devices in
another; how each wrong or missing port is refused, naming the port it is about; and
``fishdrake analyze`` of a run made that way labelling it emulated and how it ended."""

import _thread
import importlib.util
import csv
import json
import math
import os
import pathlib
import re
import signal
import subprocess
import sys
import threading
import time

import pytest

from fishdrake.analysis import analysis_rows, analyze_run, run_record
from fishdrake.hardware.rig import load_rig, save_rig

from hw_support import ServoBusEmulator, make_rig

REPO = pathlib.Path(__file__).resolve().parents[1]
SHIPPED_RIG = REPO / "hw" / "rig.yaml"
spec = importlib.util.spec_from_file_location("run_tail_flow", REPO / "hw" / "run_tail.py")
run_tail = importlib.util.module_from_spec(spec)
spec.loader.exec_module(run_tail)


def _run(tmp_path, *argv):
    out = tmp_path / "runs"
    code = run_tail.main(["--species", "trevally", "--out", str(out), *argv])
    return code, sorted(out.glob("*")) if out.exists() else []


def _summary(folder):
    return json.loads((folder / "summary.json").read_text())


@pytest.fixture
def emulate_bus():
    """``fishdrake emulate-bus --load-cell`` as docs/hardware.md starts it: (servo path, load-cell path)."""
    process = subprocess.Popen([sys.executable, "-m", "fishdrake.cli", "emulate-bus", "--load-cell"],
                               stdout=subprocess.PIPE, text=True, cwd=REPO)
    paths = {}
    try:
        for line in process.stdout:  # the two lines it prints before it waits for Ctrl-C
            match = re.match(r"(servo bus|load cell): (\S+)", line)
            if match:
                paths[match.group(1)] = match.group(2)
            if len(paths) == 2:
                break
        assert set(paths) == {"servo bus", "load cell"}, paths
        yield paths["servo bus"], paths["load cell"]
    finally:
        process.send_signal(signal.SIGINT)  # its own way out: "emulators stopped"
        rest, _ = process.communicate(timeout=60)
        assert "emulators stopped" in rest


def test_shipped_rig_runs_against_emulate_bus(tmp_path, emulate_bus, capsys):
    servo, cell = emulate_bus
    assert load_rig(SHIPPED_RIG).baud == 57600  # emulate-bus's default baud: no flag needed
    code, folders = _run(tmp_path, "--rig", str(SHIPPED_RIG), "--port", servo, "--load-cell-port", cell,
                         "--duration", "1.5")
    err = capsys.readouterr().err
    assert len(folders) == 1
    summary = _summary(folders[0])
    metadata = json.loads((folders[0] / "metadata.json").read_text())
    # It opened both emulators and drove the bus. A loaded host may end the shipped rig's
    # run as it would end a real one: more than 1 s behind real time (exit 4, "late"); the
    # host silent past the servos' 0.2 s bus watchdog, which trips it (exit 3, "watchdog");
    # the load cell's process starved past its 1 s stall_s (exit 3, "cell_stall"). Each
    # way the run says so and ends with torque off.
    outcome = (summary["status"], code)
    assert outcome in (("completed", 0), ("late", 4)) or \
        (outcome == ("fault", 3) and summary["faults"]["ended_by"]["kind"] in ("watchdog", "cell_stall")), \
        (summary, err)
    assert summary["exit_code"] == code
    assert summary["samples"] > 0 and summary["torque_off"]["all_acknowledged"]
    assert metadata["rig"]["port"] == servo and metadata["rig"]["load_cell"]["port"] == cell
    assert metadata["emulated"]["servo_bus"] and metadata["emulated"]["load_cell"]
    assert servo in metadata["emulated"]["how"] and cell in metadata["emulated"]["how"]
    assert summary["emulated"] == metadata["emulated"]
    record = run_record(folders[0])  # what analyze labels the run with
    assert record["emulated"] and record["emulation"].startswith("EMULATED servo bus and load cell")
    assert record["status"] == summary["status"]


def test_shipped_rig_without_its_load_cell_is_refused_naming_the_load_cell_port(tmp_path, capsys):
    port = load_rig(SHIPPED_RIG).load_cell.port
    if os.path.exists(port):
        pytest.skip(f"{port} exists on this machine")
    with ServoBusEmulator(ids=(1, 2, 3), baud=57600) as emu:
        code, folders = _run(tmp_path, "--rig", str(SHIPPED_RIG), "--port", emu.device_path)
        assert not emu.received  # the bus was never opened: no packet reached it
    err = capsys.readouterr().err
    assert code == 2 and folders == []  # refused before a run folder was made
    assert f"load-cell port '{port}' (load_cell.port in {SHIPPED_RIG}) does not exist" in err
    assert "--load-cell-port" in err and "--no-load-cell" in err
    assert "servo port" not in err


def test_a_missing_servo_port_is_named_as_the_servo_port(tmp_path, capsys):
    code, folders = _run(tmp_path, "--rig", str(SHIPPED_RIG), "--port", "/dev/ttyUSB-not-here", "--no-load-cell")
    err = capsys.readouterr().err
    assert code == 2 and folders == []
    assert "servo port '/dev/ttyUSB-not-here' (--port) does not exist" in err
    assert "load-cell" not in err and "load cell" not in err


def test_a_missing_servo_port_in_the_rig_file_is_named_there(tmp_path, capsys):
    rig = make_rig("/dev/ttyUSB-not-here")
    rig.load_cell.port = "/dev/ttyACM-not-here-either"
    save_rig(rig, tmp_path / "rig.yaml")
    code, folders = _run(tmp_path, "--rig", str(tmp_path / "rig.yaml"))
    err = capsys.readouterr().err
    assert code == 2 and folders == []
    assert f"servo port '/dev/ttyUSB-not-here' (port in {tmp_path / 'rig.yaml'}) does not exist" in err


def test_a_load_cell_port_that_does_not_open_leaves_a_folder_that_says_why(tmp_path, capsys):
    with ServoBusEmulator(ids=(1, 2, 3), baud=57600) as emu:
        code, folders = _run(tmp_path, "--rig", str(SHIPPED_RIG), "--port", emu.device_path,
                             "--load-cell-port", "/dev/null")  # exists, but is not a serial port
        assert not emu.received  # no packet reached the servos
    assert code == 2 and len(folders) == 1
    summary = _summary(folders[0])
    assert summary["status"] == "refused" and summary["exit_code"] == 2
    assert "cannot open load-cell port '/dev/null'" in summary["message"] and "nothing moved" in summary["message"]
    assert (folders[0] / "samples.csv").read_text().count("\n") == 1  # the header only
    err = capsys.readouterr().err
    assert "refused: cannot open load-cell port '/dev/null'" in err
    with pytest.raises(ValueError, match="refused before any motion"):
        analyze_run(folders[0])


@pytest.mark.parametrize("argv, message", [
    (["--dry-run", "--load-cell-port", "/dev/pts/9"], "a dry run starts its own load-cell emulator"),
    (["--port", "/dev/null", "--load-cell-port", ""], "--load-cell-port is empty"),
    (["--port", "/dev/pts/9", "--load-cell-port", "/dev/pts/9"], "is the servo port"),
])
def test_load_cell_flags_refused(tmp_path, capsys, argv, message):
    code, folders = _run(tmp_path, "--rig", str(SHIPPED_RIG), *argv)
    err = capsys.readouterr().err
    assert code == 2 and folders == [] and "refused before any motion" in err and message in err, err


def test_no_load_cell_runs_with_nan_thrust_on_an_emulated_bus(tmp_path, capsys):
    with ServoBusEmulator(ids=(1, 2, 3), baud=1_000_000) as emu:
        rig = make_rig(emu.device_path)
        rig.load_cell.port = "/dev/ttyACM-not-here"  # --no-load-cell overrides it
        save_rig(rig, tmp_path / "rig.yaml")
        code, folders = _run(tmp_path, "--rig", str(tmp_path / "rig.yaml"), "--no-load-cell", "--duration", "0.3")
        torque = [emu.table(i, "torque_enable") for i in (1, 2, 3)]
    assert torque == [0, 0, 0]
    summary = _summary(folders[0])
    assert (summary["status"], code) in (("completed", 0), ("degraded", 4))  # make_rig flags lateness
    assert summary["emulated"] == {"servo_bus": True, "load_cell": False, "how": summary["emulated"]["how"]}
    assert emu.device_path in summary["emulated"]["how"]
    metadata = json.loads((folders[0] / "metadata.json").read_text())
    assert metadata["rig"]["load_cell"]["port"] == ""
    with open(folders[0] / "samples.csv", newline="") as f:
        rows = list(csv.DictReader(f))
    assert rows and all(math.isnan(float(r["thrust_n"])) and math.isnan(float(r["cell_age_s"])) for r in rows)


def test_a_dry_run_without_a_load_cell_starts_only_the_bus_emulator(tmp_path, capsys):
    rig = make_rig("/dev/null-not-used", control_period_s=0.01)
    rig.load_cell.port = ""
    save_rig(rig, tmp_path / "rig.yaml")
    code, folders = _run(tmp_path, "--rig", str(tmp_path / "rig.yaml"), "--dry-run", "--no-load-cell",
                         "--duration", "0.2")
    out = capsys.readouterr().out
    assert "no load cell (--no-load-cell)" in out
    summary = _summary(folders[0])
    assert summary["emulated"]["servo_bus"] and not summary["emulated"]["load_cell"]
    assert summary["exit_code"] == code


def test_an_interrupted_dry_run_is_analyzed_as_emulated_and_interrupted(tmp_path, capsys):
    """A run folder in run_tail's real format: a dry run stopped by Ctrl-C once its log
    holds a whole drive period after the ramp (synchronised on the log, not the clock)."""
    rig = make_rig("/dev/null-not-used", control_period_s=0.01)
    rig.load_cell.port = ""
    save_rig(rig, tmp_path / "rig.yaml")
    period = 1.0 / 0.75  # trevally
    enough = run_tail.RAMP_S + period + 0.1
    done = threading.Event()

    def ctrl_c_once_a_period_is_logged():
        deadline = time.monotonic() + 300.0
        while not done.is_set() and time.monotonic() < deadline:
            for samples in (tmp_path / "runs").glob("*/samples.csv"):
                lines = samples.read_text().splitlines()
                if len(lines) > 2 and lines[-1].count(",") == lines[0].count(",") \
                        and float(lines[-1].split(",")[0]) >= enough:
                    _thread.interrupt_main()
                    return
            time.sleep(0.02)

    threading.Thread(target=ctrl_c_once_a_period_is_logged, daemon=True).start()
    try:
        code, folders = _run(tmp_path, "--rig", str(tmp_path / "rig.yaml"), "--dry-run", "--duration", "60")
    finally:
        done.set()
    assert code == 1
    result = analyze_run(folders[0])
    rows = dict(analysis_rows(result))
    assert rows["run made on"].startswith("EMULATED servo bus and load cell; known because run_tail.py --dry-run")
    assert rows["run ended"] == "INTERRUPTED, exit status 1: Ctrl-C: stopped by the user"
    assert result.periods >= 1 and result.labels[1].startswith("run ended: INTERRUPTED")


@pytest.mark.parametrize("argv, message", [
    (["--baud", "28800"], "emulator baud 28800 is not an XM430 rate"),
    (["--usb-latency-ms", "-5"], "--usb-latency-ms -5.0: must be a finite number of milliseconds ≥ 0"),
    (["--seconds", "nan"], "--seconds nan: must be a finite number of seconds > 0"),
    (["--seconds", "0"], "--seconds 0.0: must be a finite number of seconds > 0"),
    (["--ids", "1,300"], "--ids '1,300': IDs must be 0–252"),
])
def test_emulate_bus_refuses_bad_flags_in_one_line(capsys, argv, message):
    from fishdrake.cli import main

    assert main(["emulate-bus", *argv]) == 2
    out, err = capsys.readouterr()
    assert out == "" and err.strip().count("\n") == 0  # one line, no emulator started
    assert err.startswith("fishdrake emulate-bus: error: ") and message in err, err
