"""Stop signals to hw/run_tail.py, run as a separate process against an emulated bus in
this one: torque off on every servo, as the emulator's own control table shows, the log
complete and a summary written, whatever the signal and however many arrive."""

import csv
import json
import pathlib
import signal
import subprocess
import sys
import time

import pytest

from fishdrake.hardware.rig import save_rig

from hw_support import HANG_S, ServoBusEmulator, make_rig, wait_for

REPO = pathlib.Path(__file__).resolve().parents[1]




def _torque(emu):
    return [emu.table(i, "torque_enable") for i in (1, 2, 3)]


def _rows(folder):
    with open(folder / "samples.csv", newline="") as f:
        return list(csv.reader(f))


def _pending(pid):
    """Signal numbers sent to ``pid`` but not yet taken by its (C-level) handler."""
    bits = 0
    for line in pathlib.Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith(("SigPnd:", "ShdPnd:")):
            bits |= int(line.split()[1], 16)
    return {n for n in range(1, 65) if bits >> (n - 1) & 1}


@pytest.fixture
def running_tail(tmp_path):
    """Starts run_tail on an emulated bus; yields (emu, process, run folder) once the
    tail is moving (torque on, samples being logged)."""
    with ServoBusEmulator(ids=(1, 2, 3), baud=1_000_000) as emu:
        rig = make_rig(emu.device_path)
        rig.load_cell.port = ""
        save_rig(rig, tmp_path / "rig.yaml")
        out = tmp_path / "runs"
        process = subprocess.Popen(
            [sys.executable, str(REPO / "hw" / "run_tail.py"), "--species", "trevally", "--rig",
             str(tmp_path / "rig.yaml"), "--out", str(out), "--duration", "300"],
            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=tmp_path)
        try:
            wait_for(lambda: _torque(emu) == [1, 1, 1], "torque on", process=process)
            wait_for(lambda: out.exists() and any(out.iterdir()), "the run folder", process=process)
            folder = next(out.iterdir())
            wait_for(lambda: len(_rows(folder)) > 20, "samples", process=process)
            yield emu, process, folder
        finally:
            if process.poll() is None:
                process.kill()
            process.wait(timeout=HANG_S)


def _finished(emu, process, folder, signal_name):
    stdout, stderr = process.communicate(timeout=HANG_S)
    assert process.returncode == 1, (process.returncode, stdout, stderr)
    assert "Traceback" not in stderr, stderr
    assert _torque(emu) == [0, 0, 0]  # the servos' own control table
    summary = json.loads((folder / "summary.json").read_text())
    assert summary["status"] == "interrupted" and summary["message"].startswith(signal_name)
    assert summary["torque_off"] == {"acknowledged_by": [1, 2, 3], "all_acknowledged": True,
                                     "states": {"1": "off", "2": "off", "3": "off"}}
    rows = _rows(folder)
    assert all(len(r) == len(rows[0]) for r in rows)  # no partial row
    assert summary["samples"] == len(rows) - 1 >= 20
    assert "torque off (acknowledged by servos [1, 2, 3]), port released" in stderr
    # the last packets the servos heard were the torque-off writes, nothing after them
    last = [(i, a, d) for _, i, a, d in list(emu.writes)[-3:]]
    assert last == [(1, 64, b"\x00"), (2, 64, b"\x00"), (3, 64, b"\x00")]
    return summary, stderr


@pytest.mark.parametrize("signum", [signal.SIGINT, signal.SIGTERM, signal.SIGHUP],
                         ids=["SIGINT", "SIGTERM", "SIGHUP"])
def test_one_signal_stops_with_torque_off(running_tail, signum):
    emu, process, folder = running_tail
    process.send_signal(signum)
    summary, _ = _finished(emu, process, folder, signal.Signals(signum).name if signum != signal.SIGINT
                           else "Ctrl-C")
    assert summary["signals_received"] == [signal.Signals(signum).name]


@pytest.mark.parametrize("gap_s", [0.002, 0.01, 0.1], ids=["2ms", "10ms", "100ms"])
def test_two_sigints_in_a_row(running_tail, gap_s):
    emu, process, folder = running_tail
    process.send_signal(signal.SIGINT)
    time.sleep(gap_s)
    process.send_signal(signal.SIGINT)
    summary, stderr = _finished(emu, process, folder, "Ctrl-C")
    # the second one is in the summary if it came before the summary was written
    assert summary["signals_received"] in (["SIGINT"], ["SIGINT", "SIGINT"])


def test_signal_during_torque_off_does_not_cut_it_short(running_tail):
    emu, process, folder = running_tail
    # Servo 2's torque-off acknowledgement is held on the bus until released, so the
    # next signals land while run_tail waits for it, inside the torque-off sequence.
    release = emu.hold_replies(lambda packet: packet.id == 2 and packet.instruction == 0x03
                               and packet.params == bytes((64, 0, 0)))
    process.send_signal(signal.SIGTERM)
    wait_for(lambda: emu.table(2, "torque_enable") == 0, "servo 2's torque-off write", process=process)
    process.send_signal(signal.SIGINT)
    process.send_signal(signal.SIGHUP)
    wait_for(lambda: not _pending(process.pid) & {signal.SIGINT, signal.SIGHUP}, "the signals' delivery")
    assert emu.table(3, "torque_enable") == 1  # servo 3 not reached yet: still in the sequence
    release.set()
    summary, stderr = _finished(emu, process, folder, "SIGTERM")
    assert summary["signals_received"][0] == "SIGTERM" and len(summary["signals_received"]) == 3
    assert "received while stopping: ignored" in stderr
