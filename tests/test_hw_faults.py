"""The rig's faults in the run's data (issue 20): each measured on the emulator through
the real dynamixel_sdk, and each shown in samples.csv (rows flagged), summary.json and
stdout. Exclusive ports, a limp or rebooted servo, the watchdog armed before torque,
the load cell's health and line integrity, disk faults, the bounded give-up on a silent
bus, overruns, and the emulator's Status Return Level."""

import csv
import importlib.util
import json
import os
import pathlib
import re
import resource
import signal
import subprocess
import sys
import time

import pytest
from dynamixel_sdk import COMM_RX_TIMEOUT, COMM_SUCCESS

from fishdrake.hardware import loadcell as lc
from fishdrake.hardware import protocol as p
from fishdrake.hardware.device import BusFault, ServoLimp, TailBus
from fishdrake.hardware.portlock import PortBusy, PortLock
from fishdrake.hardware.rig import give_up_time_s, save_rig, servo_check_interval_s
from fishdrake.hardware.dry_run import DRY_RUN_CELL_STALL_S
from fishdrake.hardware.run_log import count_overruns

from hw_support import (HANG_S, ServoBusEmulator, make_rig, run_into, sdk_session, start_bus,
                        wait_for)

REPO = pathlib.Path(__file__).resolve().parents[1]
spec = importlib.util.spec_from_file_location("run_tail", REPO / "hw" / "run_tail.py")
run_tail = importlib.util.module_from_spec(spec)
spec.loader.exec_module(run_tail)

PERIOD = 0.01




def _rig_file(tmp_path, name="rig.yaml", load_cell=False, **changes):
    rig = make_rig("/dev/null-not-used", **{"control_period_s": PERIOD, **changes})
    if not load_cell:
        rig.load_cell.port = ""
    path = tmp_path / name
    save_rig(rig, path)
    return path


def _run(tmp_path, rig, *extra):
    return run_into(run_tail, tmp_path, rig, *extra)


def _rows(folder):
    with open(folder / "samples.csv", newline="") as f:
        return list(csv.DictReader(f))


def _summary(folder):
    return json.loads((folder / "summary.json").read_text())


def _torque(emu, ids=(1, 2, 3)):
    return [emu.table(i, "torque_enable") for i in ids]


# 1. Exclusive ports -------------------------------------------------------------------

def test_a_second_run_on_the_same_port_is_refused_naming_the_first(tmp_path, capsys):
    """Run A (a separate process) drives the emulated bus; run B on the same port is
    refused in one line naming A's PID, and not one packet of B reaches A's servos."""
    with ServoBusEmulator(ids=(1, 2, 3), baud=1_000_000) as emu:
        rig = make_rig(emu.device_path)
        rig.load_cell.port = ""
        save_rig(rig, tmp_path / "rig.yaml")
        out = tmp_path / "runs_a"
        env = dict(os.environ, FISHDRAKE_LOCK_DIR=str(tmp_path / "locks"))
        a = subprocess.Popen([sys.executable, str(REPO / "hw" / "run_tail.py"), "--species", "trevally",
                              "--rig", str(tmp_path / "rig.yaml"), "--out", str(out), "--duration", "300"],
                             stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env)
        try:
            wait_for(lambda: out.exists() and any(out.iterdir()) and len(_rows(next(out.iterdir()))) > 20,
                      "run A's samples", process=a)
            folder_a = next(out.iterdir())
            before = len(emu.received)
            os.environ["FISHDRAKE_LOCK_DIR"] = env["FISHDRAKE_LOCK_DIR"]
            try:
                code, folders = _run(tmp_path, tmp_path / "rig.yaml", "--duration", "1")
            finally:
                del os.environ["FISHDRAKE_LOCK_DIR"]
            b_packets = [raw[7] for raw in list(emu.received)[before:]]
            assert code == 2 and folders == []
            err = capsys.readouterr().err.strip().splitlines()
            assert len(err) == 1, err
            assert re.search(rf"refused before any motion: servo port {re.escape(emu.device_path)} is in use by "
                             rf"PID {a.pid} \(.*run_tail\.py", err[0]), err
            # A's loop sends only sync writes, sync reads, the bulk reads that bring the supply
            # voltage every supply_voltage_every cycles and its health-check READs: no PING or
            # WRITE (B's start-up) reached the servos, and A's tail is still on.
            assert set(b_packets) <= {p.SYNC_WRITE, p.SYNC_READ, p.BULK_READ, p.READ}, b_packets
            assert _torque(emu) == [1, 1, 1]
            rows_then = len(_rows(folder_a))
            wait_for(lambda: len(_rows(folder_a)) > rows_then + 10, "run A going on", process=a)
        finally:
            a.send_signal(signal.SIGINT)
            a.communicate(timeout=HANG_S)
        assert a.returncode == 1 and _torque(emu) == [0, 0, 0]


def test_a_held_load_cell_port_is_refused_naming_the_holder(tmp_path, monkeypatch):
    monkeypatch.setenv("FISHDRAKE_LOCK_DIR", str(tmp_path / "locks"))
    with lc.LoadCellEmulator(rate_hz=50) as emu:
        with lc.LoadCellReader(emu.device_path) as first:
            first.wait_for_samples(1)
            with pytest.raises(PortBusy, match=rf"load-cell port {re.escape(emu.device_path)} is in use by "
                                               rf"PID {os.getpid()} "):
                lc.LoadCellReader(emu.device_path).open()
        with lc.LoadCellReader(emu.device_path) as again:  # released on close
            again.wait_for_samples(1)


def test_a_port_another_program_holds_exclusively_is_refused(tmp_path, monkeypatch):
    """A program that flocks the device itself (pyserial's exclusive=True does) is
    named as such, before any byte reaches the bus."""
    import fcntl
    monkeypatch.setenv("FISHDRAKE_LOCK_DIR", str(tmp_path / "locks"))
    with ServoBusEmulator(ids=(1, 2, 3), baud=1_000_000) as emu:
        fd = os.open(emu.device_path, os.O_RDWR | os.O_NOCTTY)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            bus = TailBus.from_rig(make_rig(emu.device_path), log=None)
            with pytest.raises(PortBusy, match="held exclusively by another process"):
                bus.open()
            assert emu.transactions == 0
        finally:
            os.close(fd)
        assert PortLock(emu.device_path).acquire().held  # nothing left held by the refused open


# 2. Limp servos, the watchdog, the servo-side limits -----------------------------------

@pytest.mark.parametrize("fault,why", [("reboot", r"its RAM went back to defaults \(a reboot or brown-out\)"),
                                       ("limp", r"Torque Enable reads 0 .* it dropped torque")])
def test_a_servo_found_limp_stops_the_run_naming_joint_and_time(tmp_path, capsys, fault, why):
    code, folders = _run(tmp_path, _rig_file(tmp_path), "--dry-run", "--duration", "20",
                         "--inject", f"{fault}:2@1.2")
    assert code == 3
    rows, summary = _rows(folders[0]), _summary(folders[0])
    assert summary["status"] == "fault"
    assert re.search(rf"servo ID 2 \(joint2\) found limp mid-run: .*{why}", summary["message"])
    ended = summary["faults"]["ended_by"]
    assert ended["kind"] == "limp" and ended["joints"] == ["joint2"] and ended["servo_ids"] == [2]
    # The row that found it is logged and flagged, and is the last one.
    assert rows[-1]["flags"] == "limp:joint2" and float(rows[-1]["t_s"]) == pytest.approx(ended["t_s"])
    # Found within the bound the rig file sets: the rows since the last check that saw
    # it holding number at most health_check_every × 3 servos (+ the finding row).
    a, b = summary["faults"]["suspect_rows_t_s"]
    assert a <= b == ended["t_s"]
    suspect = [r for r in rows if a < float(r["t_s"]) <= b]
    assert 1 <= len(suspect) <= 2 * 3 + 1
    # Those rows, the servo possibly limp already, are marked "suspect" in samples.csv
    # (issue 29); every row before them is clean.
    assert [r["flags"] for r in suspect[:-1]] == ["suspect"] * (len(suspect) - 1)
    assert all(r["flags"] == "" for r in rows if float(r["t_s"]) <= a)
    assert summary["faults"]["rows_flagged"] == {"limp:joint2": 1, **({"suspect": len(suspect) - 1}
                                                                     if len(suspect) > 1 else {})}
    # Torque off on the others (and on it): all three answer.
    assert summary["torque_off"] == {"acknowledged_by": [1, 2, 3], "all_acknowledged": True,
                                     "states": {"1": "off", "2": "off", "3": "off"}}
    out = capsys.readouterr().out
    assert re.search(r"fault: limp \(joint2\) at t = \d+\.\d+ s: servo ID 2", out)
    assert "last seen holding torque" in out


def test_a_rebooted_servo_is_found_by_the_device_layer(monkeypatch, tmp_path):
    monkeypatch.setenv("FISHDRAKE_LOCK_DIR", str(tmp_path / "locks"))
    with ServoBusEmulator(ids=(1, 2, 3), baud=1_000_000) as emu:
        bus = start_bus(emu, health_check_every=1)
        try:
            for _ in range(3):
                assert bus.cycle([0.0, 0.0, 0.0])
            assert set(bus.verified_at) == {1, 2, 3}
            emu.reboot_servo(3)
            assert (emu.table(3, "torque_enable"), emu.table(3, "bus_watchdog")) == (0, 0)
            with pytest.raises(ServoLimp, match=r"servo ID 3 \(joint3\) found limp .*Bus Watchdog reads 0 "
                                                r"\(armed to 100 at start-up\)"):
                for _ in range(3):  # one servo per cycle: servo 3 within three
                    bus.cycle([0.0, 0.0, 0.0])
        finally:
            bus.close()
        assert _torque(emu) == [0, 0, 0]


def test_torque_waits_for_the_first_cycle_and_the_watchdog_goes_first(monkeypatch, tmp_path):
    """open() configures but leaves torque off (however long the host then takes, no
    watchdog can trip); the first cycle arms the watchdog, then switches torque on."""
    monkeypatch.setenv("FISHDRAKE_LOCK_DIR", str(tmp_path / "locks"))
    with ServoBusEmulator(ids=(1, 2, 3), baud=1_000_000) as emu:
        bus = TailBus.from_rig(make_rig(emu.device_path, bus_watchdog_s=0.2), log=None).open()
        try:
            assert _torque(emu) == [0, 0, 0] and [emu.table(i, "bus_watchdog") for i in (1, 2, 3)] == [0, 0, 0]
            time.sleep(0.3)  # longer than the watchdog: nothing is armed, nothing trips
            assert bus.cycle([0.1, 0.1, 0.1])
            # Armed at 10 × 20 ms; a loaded host that pauses this test past those 0.2 s before
            # the read lets it trip (it then reads back 0xFF, −1), which needs it armed too.
            assert _torque(emu) == [1, 1, 1]
            assert all(emu.table(i, "bus_watchdog") in (10, 0xFF) for i in (1, 2, 3))
            writes = [(i, a, d) for _, i, a, d in emu.writes if a in (64, 98) and d != b"\x00"]
            assert writes == [(1, 98, b"\x0a"), (2, 98, b"\x0a"), (3, 98, b"\x0a"),
                              (1, 64, b"\x01"), (2, 64, b"\x01"), (3, 64, b"\x01")]
        finally:
            bus.close()


def test_servo_limits_come_from_the_rig_file(monkeypatch, tmp_path):
    monkeypatch.setenv("FISHDRAKE_LOCK_DIR", str(tmp_path / "locks"))
    with ServoBusEmulator(ids=(1, 2, 3), baud=1_000_000) as emu:
        bus = start_bus(emu, shutdown_bits=53, pwm_limit=600, current_limit=900)
        try:
            for i in (1, 2, 3):
                assert (emu.table(i, "shutdown"), emu.table(i, "pwm_limit"), emu.table(i, "current_limit")) \
                    == (53, 600, 900)
            # the emulated servo honours the PWM limit: its drive never exceeds 600
            assert bus.cycle([0.8, 0.8, 0.8])
            time.sleep(0.05)
            assert all(abs(emu.table(i, "present_pwm")) <= 600 for i in (1, 2, 3))
        finally:
            bus.close()


# 3. The load cell's health --------------------------------------------------------------

def test_crc8_is_the_standard_crc8():
    # CRC-8 with polynomial 0x07, initial 0: the catalogued check value of "123456789" is 0xF4.
    assert lc.crc8(b"123456789") == 0xF4
    line = lc.format_line(7, -8123)
    assert line == f"HX711,7,-8123,{lc.crc8(b'HX711,7,-8123'):02X}"
    assert lc.parse_sample(line) == ("ok", -8123, 7)


def test_line_integrity_rejects_corrupt_and_joined_lines():
    good = lc.format_line(12, 1000)
    assert lc.parse_sample(good + "\r\n") == ("ok", 1000, 12)
    bad = good[:-2] + ("00" if good[-2:] != "00" else "11")
    assert lc.parse_sample(bad)[0] == "checksum"
    # lost bytes between two protocol-2 lines: the joined text fails
    joined = good + lc.format_line(13, 1010)[len("HX711,") + 1:]
    assert lc.parse_sample(joined)[0] in ("checksum", "garbled")
    # the old format is still read (no integrity): the same join passes as one reading
    assert lc.parse_sample("HX711,1000") == ("old", 1000, None)
    assert lc.parse_sample("HX711,1000" + "010") == ("old", 1000010, None)
    assert lc.parse_sample("HX711,8388608")[0] == "range"
    assert lc.parse_sample(lc.BANNER)[0] == "banner"


def _reader_counts(emu_kwargs, act, max_jump_counts=2.2e5, wait=12):
    warnings = []
    with lc.LoadCellEmulator(rate_hz=50, noise_counts=0, **emu_kwargs) as emu:
        with lc.LoadCellReader(emu.device_path, calibration=lc.LoadCellCalibration(84000.0, 2.2e5),
                               max_jump_counts=max_jump_counts, warn=warnings.append) as reader:
            reader.wait_for_samples(3)
            act(emu, reader)
            reader.wait_for_samples(wait)
            return reader, warnings


def test_joined_lines_of_the_old_format_are_rejected_as_a_jump_with_a_warning(monkeypatch, tmp_path):
    """The issue's case: HX711,1000 + 010 read as 1000010 (a 4.1 N spike at 2.2e5
    counts/N). With the old format only the plausibility check can catch it."""
    monkeypatch.setenv("FISHDRAKE_LOCK_DIR", str(tmp_path / "locks"))
    reader, warnings = _reader_counts({"protocol": 1, "offset_counts": 1000.0}, lambda emu, r: emu.join_next())
    raws = [raw for _, raw in reader.samples]
    assert reader.protocol == 1 and len(warnings) == 1 and "old line format" in warnings[0]
    assert reader.counts["old_format"] > 10
    assert reader.counts["jump_rejected"] == 1 and max(raws) == 1000  # 1000 + 1000·1000 + 10 never kept


def test_joined_lines_of_protocol_2_fail_their_checksum_and_count_as_lost(monkeypatch, tmp_path):
    monkeypatch.setenv("FISHDRAKE_LOCK_DIR", str(tmp_path / "locks"))
    before = {}

    def join(emu, reader):
        before.update(reader.counts)
        emu.join_next()

    reader, warnings = _reader_counts({"offset_counts": 1000.0}, join, max_jump_counts=0)
    assert warnings == [] and reader.protocol == 2
    rejected = lambda counts: counts.get("checksum", 0) + counts.get("garbled", 0)  # noqa: E731
    assert rejected(reader.counts) - rejected(before) == 1
    assert reader.counts["lost"] == 2  # the two lines that were joined
    assert {raw for _, raw in reader.samples} == {1000}


def test_saturation_codes_are_not_thrust(monkeypatch, tmp_path):
    monkeypatch.setenv("FISHDRAKE_LOCK_DIR", str(tmp_path / "locks"))
    seen = []

    def saturate_and_look(emu, reader):
        emu.saturate(1)
        reader.wait_for_samples(2)
        seen.extend(raw for _, raw in reader.samples)

    reader, _ = _reader_counts({}, saturate_and_look)
    assert reader.counts["saturated"] == 1 and lc.RAW_MAX in seen
    assert lc.LoadCellCalibration(84000.0, 2.2e5).newtons(lc.RAW_MAX) > 37  # what used to be logged
    monitor = lc.LoadCellMonitor(reader)
    with reader._lock:
        reader.samples.append((time.monotonic(), lc.RAW_MAX))
    thrust, age, flags = monitor.sample(time.monotonic())
    assert thrust != thrust and "cell_saturated" in flags  # NaN, flagged


@pytest.mark.parametrize("action", ["stop", "flag"])
def test_a_stalled_load_cell_stops_the_run_or_is_flagged(tmp_path, capsys, action):
    rig = _rig_file(tmp_path, load_cell=True)
    text = rig.read_text().replace("stall_action: stop", f"stall_action: {action}")
    rig.write_text(text)
    # A dry run calls its emulated load cell stalled after DRY_RUN_CELL_STALL_S (5 s, past
    # the rig file's 1 s: the emulator is a thread on a shared CPU), so the stall is 7 s.
    code, folders = _run(tmp_path, rig, "--dry-run", "--duration", "10", "--inject", "cellstall:7@1.0")
    rows, summary = _rows(folders[0]), _summary(folders[0])
    stalled = [r for r in rows if "cell_stall" in r["flags"].split(";")]
    assert stalled, "no row flagged"
    # a flagged row's reading is older than the 5 s bound; an unflagged one is not (the
    # log rounds the age to 0.1 ms, so an age just past the bound may read as the bound)
    assert all(float(r["cell_age_s"]) >= DRY_RUN_CELL_STALL_S for r in stalled)
    assert all(float(r["cell_age_s"]) <= DRY_RUN_CELL_STALL_S for r in rows if "cell_stall" not in r["flags"])
    cell = summary["load_cell"]
    assert cell["stall_events"] == 1 and cell["rows_flagged"]["cell_stall"] == len(stalled)
    assert summary["faults"]["rows_flagged"]["cell_stall"] == len(stalled)
    out = capsys.readouterr().out
    assert "stalls 1" in out
    if action == "stop":
        assert code == 3 and summary["status"] == "fault"
        assert summary["faults"]["ended_by"]["kind"] == "cell_stall" and len(stalled) == 1
        assert rows[-1] is not None and "cell_stall" in rows[-1]["flags"]
        assert re.search(r"load cell on \S+ stalled: no reading for 5\.\d+ s \(stall_s 5\.0 s\)", summary["message"])
        assert "fault: cell_stall" in out
    else:
        assert summary["status"] in ("completed", "degraded") and code in (0, 4)
        assert float(rows[-1]["t_s"]) > 9.9  # ran to the end
        # The 7 s stall passes the 5 s bound for 2 s of host time: rows are flagged over about
        # that. Host time, the clock the stall and the readings' age run on: on a loaded host
        # the run's own clock t_s falls behind it (12 Hz of 100 Hz at load 19; 0.26 s of t_s).
        assert 0.5 < float(stalled[-1]["host_time_s"]) - float(stalled[0]["host_time_s"]) < 2.5


def test_a_disconnected_load_cell_is_a_fault(tmp_path, capsys):
    code, folders = _run(tmp_path, _rig_file(tmp_path, load_cell=True), "--dry-run", "--duration", "6",
                         "--inject", "celldisconnect@1.0")
    rows, summary = _rows(folders[0]), _summary(folders[0])
    assert code == 3 and summary["faults"]["ended_by"]["kind"] == "cell_disconnected"
    assert "cell_disconnected" in rows[-1]["flags"] and summary["load_cell"]["disconnected"]
    assert "disconnected" in summary["message"] and "DISCONNECTED" in capsys.readouterr().out
    assert summary["torque_off"]["all_acknowledged"]


def test_joined_and_saturated_readings_are_flagged_in_a_dry_run(tmp_path, capsys):
    code, folders = _run(tmp_path, _rig_file(tmp_path, load_cell=True), "--dry-run", "--duration", "3",
                         "--inject", "celljoin@1.0", "--inject", "cellsaturate@1.5")
    rows, summary = _rows(folders[0]), _summary(folders[0])
    assert summary["status"] in ("completed", "degraded")
    cell = summary["load_cell"]
    assert cell["lines"]["bad_checksum"] + cell["lines"]["garbled"] == 1 and cell["lines"]["lost"] >= 2
    assert cell["readings"]["saturated"] == 1
    flagged = summary["faults"]["rows_flagged"]
    assert flagged.get("cell_bad_line") == 1 and flagged.get("cell_saturated", 0) >= 1
    assert all(r["thrust_n"] == "nan" for r in rows if "cell_saturated" in r["flags"])
    assert "1 saturated" in capsys.readouterr().out


# 4. Disk faults ---------------------------------------------------------------------------

def test_output_that_is_a_file_is_refused_before_anything_starts(tmp_path, capsys):
    (tmp_path / "runs").write_text("not a folder")
    code, _ = run_tail.main(["--species", "trevally", "--rig", str(_rig_file(tmp_path)), "--out",
                             str(tmp_path / "runs"), "--dry-run"]), None
    captured = capsys.readouterr()
    assert code == 2 and "dry run:" not in captured.out  # the emulators never started
    assert re.search(r"refused before any motion: --out \S+runs: is a file, not a folder", captured.err)


def _mount_tmpfs(path, options):
    if os.geteuid() != 0:
        pytest.skip("mounting a small or read-only file system needs root")
    path.mkdir()
    result = subprocess.run(["mount", "-t", "tmpfs", "-o", options, "tmpfs", str(path)], capture_output=True)
    if result.returncode:
        pytest.skip(f"cannot mount tmpfs here: {result.stderr.decode().strip()}")


@pytest.fixture
def small_disk(tmp_path):
    mounted = []

    def mount(options):
        path = tmp_path / f"disk{len(mounted)}"
        _mount_tmpfs(path, options)
        mounted.append(path)
        return path
    yield mount
    for path in mounted:
        subprocess.run(["umount", "-l", str(path)], capture_output=True)


def test_read_only_output_is_refused_before_the_emulators_start(tmp_path, capsys, small_disk):
    disk = small_disk("size=1m,ro")
    code = run_tail.main(["--species", "trevally", "--rig", str(_rig_file(tmp_path)), "--out",
                          str(disk / "runs"), "--dry-run"])
    captured = capsys.readouterr()
    assert code == 2 and "dry run:" not in captured.out
    err = captured.err.strip().splitlines()
    assert len(err) == 1 and re.search(r"--out \S+: is on a read-only file system; give a writable folder", err[0])


@pytest.mark.skipif(os.geteuid() == 0, reason="root writes through permissions")
def test_output_without_write_permission_is_refused_before_the_emulators_start(tmp_path, capsys):
    locked = tmp_path / "locked"
    locked.mkdir(mode=0o555)
    code = run_tail.main(["--species", "trevally", "--rig", str(_rig_file(tmp_path)), "--out",
                          str(locked / "runs"), "--dry-run"])
    captured = capsys.readouterr()
    assert code == 2 and "dry run:" not in captured.out
    assert re.search(r"--out \S+: is not writable \(permission denied\)", captured.err)


def test_a_log_larger_than_the_free_space_is_refused(tmp_path, capsys, small_disk):
    disk = small_disk("size=2m")
    code = run_tail.main(["--species", "trevally", "--rig", str(_rig_file(tmp_path)), "--out",
                          str(disk), "--dry-run", "--duration", "600"])
    # 600 s at 100 Hz × 22 values × 24 bytes + 1 MiB = 31.2 MiB > 2 MiB
    assert code == 2
    assert re.search(r"--out \S+: \d\.\d MiB free, but a 600 s log at 100 Hz can take up to 31\.2 MiB",
                     capsys.readouterr().err)


def _whole_rows(path):
    text = path.read_text()
    lines = text.split("\n")
    assert text.endswith("\n"), "the log ends in a half row"
    width = len(next(csv.reader([lines[0]])))
    assert all(len(r) == width for r in csv.reader(lines[1:-1]))
    return len(lines) - 2


def test_a_full_disk_mid_run_is_a_fault_with_torque_off_and_whole_rows(tmp_path, capsys, small_disk):
    """Another program fills the disk once the run has logged 50 rows: ENOSPC mid-run."""
    import threading
    disk = small_disk("size=4m")  # room for the 30 s log's bound (2.6 MiB), then filled

    def fill_once_logging():
        deadline = time.monotonic() + HANG_S
        while time.monotonic() < deadline:
            logs = list(disk.glob("*/samples.csv"))
            if logs and logs[0].read_text().count("\n") > 50:
                try:
                    with open(disk / "filler", "wb") as f:
                        while True:
                            f.write(b"\0" * 4096)
                            f.flush()
                except OSError:
                    return
            time.sleep(0.01)

    threading.Thread(target=fill_once_logging, daemon=True).start()
    code = run_tail.main(["--species", "trevally", "--rig", str(_rig_file(tmp_path)), "--out", str(disk),
                          "--dry-run", "--duration", "30"])
    out = capsys.readouterr().out
    folder = next(path for path in disk.iterdir() if path.is_dir())
    assert code == 3
    rows = _whole_rows(folder / "samples.csv")
    moved = re.search(r"summary\.json could not be written in \S+ \(No space left on device\); written "
                      r"to (\S+)", out)
    path = pathlib.Path(moved.group(1)) if moved else folder / "summary.json"
    summary = json.loads(path.read_text())
    assert summary["status"] == "fault" and summary["faults"]["ended_by"] == {"kind": "disk", "errno": "ENOSPC"}
    assert "No space left on device" in summary["message"] and summary["samples"] == rows > 50
    assert summary["torque_off"]["all_acknowledged"]
    assert "run fault" in out


def test_a_file_size_limit_mid_run_is_a_fault_with_whole_rows(tmp_path):
    """Without root: a file-size limit (RLIMIT_FSIZE, EFBIG) stops samples.csv growing
    mid-run, as a full disk does; summary.json (small) is still written."""
    rig = _rig_file(tmp_path)
    out = tmp_path / "runs"
    limit = 64 * 1024

    def limit_file_size():
        resource.setrlimit(resource.RLIMIT_FSIZE, (limit, limit))

    result = subprocess.run([sys.executable, str(REPO / "hw" / "run_tail.py"), "--species", "trevally", "--rig",
                             str(rig), "--out", str(out), "--dry-run", "--duration", "20"],
                            preexec_fn=limit_file_size, capture_output=True, text=True, timeout=HANG_S * 2,
                            env=dict(os.environ, FISHDRAKE_LOCK_DIR=str(tmp_path / "locks")))
    folder = next(out.iterdir())
    assert result.returncode == 3, result.stderr
    assert "Traceback" not in result.stderr
    rows = _whole_rows(folder / "samples.csv")
    assert (folder / "samples.csv").stat().st_size <= limit
    summary = _summary(folder)
    assert summary["faults"]["ended_by"] == {"kind": "disk", "errno": "EFBIG"}
    assert summary["samples"] == rows and summary["torque_off"]["all_acknowledged"]
    assert "run fault" in result.stdout and "File too large" in result.stdout


# 5. Bounded give-up ---------------------------------------------------------------------------

def test_giving_up_on_a_silent_bus_makes_the_bounded_number_of_waits(monkeypatch, tmp_path):
    """Every servo silent (power cut, adapter still there). With no error budget the
    first failing cycle ends the run: its sync read (1), the settle's max_retries + 2
    barriers (then a drain wait, which sends nothing; the bus now counts as silent), one
    ping per servo plus one barrier each, one torque-off write per servo plus one
    barrier each: 1 + 4 + 6 + 6 = 17 requests that wait, no more (before: every request
    retried max_retries times with full settles), and give_up_time_s bounds their waits."""
    monkeypatch.setenv("FISHDRAKE_LOCK_DIR", str(tmp_path / "locks"))
    with ServoBusEmulator(ids=(1, 2, 3), baud=1_000_000) as emu:
        rig = make_rig(emu.device_path, error_budget_s=0.0, reply_timeout_s=0.1, bus_watchdog_s=2.0)
        bus = TailBus.from_rig(rig, log=None).open()
        assert bus.cycle([0, 0, 0])
        for i in (1, 2, 3):
            emu.set_silent(i)
        before = len(emu.received)
        with pytest.raises(BusFault, match=r"not answering: servo ID 1 \(joint1\), servo ID 2 \(joint2\), "
                                           r"servo ID 3 \(joint3\)"):
            bus.cycle([0, 0, 0])
        bus.close()
        sent = [raw[7] for raw in list(emu.received)[before:]]
    waiting = [inst for inst in sent if inst != p.SYNC_WRITE]
    assert waiting == [p.SYNC_READ] + [p.READ] * (rig.max_retries + 2) + [p.PING, p.READ] * 3 \
        + [p.WRITE, p.READ] * 3
    t = 80 * 10 / rig.baud + rig.reply_timeout_s  # the longest request's wait
    assert give_up_time_s(rig) >= (len(waiting) + 1) * t + rig.error_budget_s  # + the drain


def test_the_shipped_rig_gives_up_within_its_ceiling():
    from fishdrake.hardware.rig import load_rig
    rig = load_rig()
    assert give_up_time_s(rig) <= rig.give_up_max_s == 3.0
    assert servo_check_interval_s(rig) == pytest.approx(10 * 3 * 0.025)
    assert servo_check_interval_s(rig) <= rig.servo_check_max_s


# 6. Overruns, --port, the emulator's Status Return Level -----------------------------------------

def test_overruns_are_updates_more_than_a_tenth_of_a_period_late():
    period = 0.025
    host = [0.0, 0.025, 0.05, 0.08, 0.1049, 0.1325, 0.2]  # intervals 25, 25, 30, 24.9, 27.6, 67.5 ms
    assert count_overruns(host, period) == 3  # 30, 27.6 and 67.5 ms exceed 27.5 ms


@pytest.mark.parametrize("argv,pattern", [
    (["--port", ""], r"--port is empty; give the servo bus device"),
    (["--port", "/dev/pts/0", "--dry-run"], r"--port /dev/pts/0: a dry run starts its own servo-bus emulator"),
    (["--dry-run", "--duration", "1e9"], r"--duration 1e\+09 s is too long; allowed: up to 3600 s"),
    (["--dry-run", "--dry-run-baud", "28800"], r"--dry-run-baud 28800 is not supported; allowed: 0 \(the rig"),
    (["--dry-run-baud", "57600"], r"--dry-run-baud 57600: only for --dry-run"),
    (["--dry-run", "--inject", "reboot@1"], r"reboot needs a servo ID, e.g. reboot:3@1\.0"),
    (["--dry-run", "--inject", "cellstall:-1@1"], r"--inject 'cellstall:-1@1': use KIND"),
    (["--dry-run", "--no-load-cell", "--inject", "celljoin@1"], r"a load-cell fault needs the load cell"),
])
def test_bad_run_arguments_are_refused_before_the_emulators_start(tmp_path, capsys, argv, pattern):
    out = tmp_path / "runs"
    code = run_tail.main(["--species", "trevally", "--rig", str(_rig_file(tmp_path)), "--out", str(out), *argv])
    captured = capsys.readouterr()
    assert code == 2 and not out.exists() and "dry run:" not in captured.out
    err = captured.err.strip().splitlines()
    assert len(err) == 1 and re.search(pattern, err[0]), err


def test_dry_run_baud_is_said_and_recorded(tmp_path, capsys):
    rig = _rig_file(tmp_path, baud=57600, control_period_s=0.025)
    code, folders = _run(tmp_path, rig, "--dry-run", "--duration", "0.5", "--no-load-cell")
    metadata = json.loads((folders[0] / "metadata.json").read_text())
    assert metadata["rig"]["baud"] == 1_000_000 and metadata["rig"]["control_period_s"] == 0.025
    assert "at 1000000 baud (the rig file's 57600 baud cycle is 19 ms of the 25 ms period" in capsys.readouterr().out
    code, folders = _run(tmp_path, rig, "--dry-run", "--duration", "0.5", "--no-load-cell", "--dry-run-baud", "0")
    assert json.loads((folders[-1] / "metadata.json").read_text())["rig"]["baud"] == 57600


@pytest.fixture
def sdk_bus():
    with sdk_session() as session:
        yield session


def test_status_return_level_follows_the_emanual(sdk_bus):
    """e-Manual: 0 answers PING only, 1 PING and READ, 2 everything (the SDK cannot
    know, so an unanswered write times out)."""
    emu, port, ph = sdk_bus
    # The status of a write is decided after the write took effect: setting level 1 gets none.
    assert ph.write1ByteTxRx(port, 1, 68, 1)[0] == COMM_RX_TIMEOUT and emu.table(1, "status_return_level") == 1
    assert ph.write1ByteTxRx(port, 1, 65, 1)[0] == COMM_RX_TIMEOUT  # a WRITE at level 1: no status ...
    assert emu.table(1, "led") == 1  # ... but carried out
    assert ph.read1ByteTxRx(port, 1, 65) == (1, COMM_SUCCESS, 0)  # a READ is answered
    assert ph.ping(port, 1)[1] == COMM_SUCCESS
    assert ph.write1ByteTxRx(port, 1, 68, 0)[0] == COMM_RX_TIMEOUT
    assert ph.read1ByteTxRx(port, 1, 65)[1] == COMM_RX_TIMEOUT  # level 0: no READ status either
    assert ph.ping(port, 1)[1] == COMM_SUCCESS  # PING always
    emu.servos[1].reboot()  # RAM: back to level 2
    assert ph.write1ByteTxRx(port, 1, 65, 0) == (COMM_SUCCESS, 0)


def test_a_servo_left_at_status_return_level_1_is_set_back_to_2(monkeypatch, tmp_path):
    monkeypatch.setenv("FISHDRAKE_LOCK_DIR", str(tmp_path / "locks"))
    with ServoBusEmulator(ids=(1, 2, 3), baud=1_000_000) as emu:
        emu.servos[2].table[68] = 1
        messages = []
        bus = start_bus(emu, messages)
        try:
            assert emu.table(2, "status_return_level") == 2 and bus.cycle([0, 0, 0])
            assert any("servo ID 2 (joint2): Status Return Level was below 2" in m for m in messages)
        finally:
            bus.close()
