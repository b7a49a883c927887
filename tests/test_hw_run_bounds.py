"""Issue 29, item 6: the give-up ceiling, the rows before a detected fault marked
suspect, the exact torque state after a failed start-up, and every servo read back after
a host hold-up longer than the bus watchdog — through the real SDK on the emulated bus."""

import csv
import time

import pytest

from fishdrake.hardware import protocol as p
from fishdrake.hardware.device import BusFault, TailBus
from fishdrake.hardware.rig import GIVE_UP_CEILING_S, give_up_time_s, load_rig, save_rig
from fishdrake.hardware.run_log import flag_suspect_rows

from hw_support import ServoBusEmulator, make_rig, start_bus


def test_give_up_ceiling_is_at_most_10_s_and_enforced(tmp_path):
    assert GIVE_UP_CEILING_S <= 10.0
    # the probe: give_up_max_s raised to 15 s for a rig whose frozen bus took 10.2 s
    rig = make_rig("/dev/ttyUSB0", reply_timeout_s=0.5, give_up_max_s=10.0)
    # 98 B: the cycle's bulk read, (10 + 5·3) + 3·(11 + 10) + 10 (the first servo's block reaches 144)
    assert give_up_time_s(rig) == pytest.approx(20 * (98e-5 + 0.5) + 0.15 + 0.02)  # 10.19 s
    for value, ok in ((15.0, False), (10.0001, False), (10.0, True)):
        save_rig(make_rig("/dev/ttyUSB0", give_up_max_s=value), tmp_path / "rig.yaml")
        if ok:
            assert load_rig(tmp_path / "rig.yaml").give_up_max_s == value
        else:
            with pytest.raises(ValueError, match=rf"give_up_max_s = {value}( s)? s is not allowed; allowed: a "
                                                 rf"finite number in \(0, 10\] s"):
                load_rig(tmp_path / "rig.yaml")
    save_rig(rig, tmp_path / "slow.yaml")  # 10.19 s > 10 s: no give_up_max_s lets it through
    with pytest.raises(ValueError, match=r"take up to 10\.19 s to give up on .*past the ceiling of 10 s no "
                                         r"give_up_max_s is allowed"):
        load_rig(tmp_path / "slow.yaml")


def test_flag_suspect_rows_marks_only_the_open_span(tmp_path):
    path = tmp_path / "samples.csv"
    with open(path, "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["t_s", "x", "flags"])
        for k, flags in enumerate(["", "", "comm", "", "", "limp:joint2"]):
            w.writerow([f"{0.01 * k:.6f}", k, flags])
        f.write("0.060000,6")  # a cut last row (a kill mid-write) stays as it was
    assert flag_suspect_rows(path, 0.01, 0.05) == 3
    with open(path, newline="") as f:
        rows = list(csv.reader(f))
    assert [r[2] for r in rows[1:7]] == ["", "", "comm;suspect", "suspect", "suspect", "limp:joint2"]
    assert rows[7] == ["0.060000", "6"]
    assert sorted(q.name for q in tmp_path.iterdir()) == ["samples.csv"]  # renamed into place, nothing left


def test_failed_start_up_says_torque_was_never_switched_on(tmp_path, monkeypatch):
    """Servo 2 silent from the start: the ping of the start-up fails. Before, the message
    said its torque "may still be on"; no torque-on was ever sent and nothing ever came from
    ID 2, so it says there is nothing there to switch off (no power-supply advice)."""
    monkeypatch.setenv("FISHDRAKE_LOCK_DIR", str(tmp_path / "locks"))
    messages = []
    with ServoBusEmulator(ids=(1, 2, 3), baud=1_000_000) as emu:
        emu.set_silent(2)
        bus = TailBus.from_rig(make_rig(emu.device_path, reply_timeout_s=0.1), log=messages.append)
        with pytest.raises(BusFault, match=r"servo ID 2"):
            bus.open()
        assert [emu.table(i, "torque_enable") for i in (1, 3)] == [0, 0]
        assert not any(d == b"\x01" and a == 64 for _, _, a, d in emu.writes)  # no torque-on ever sent
    assert bus.torque_states() == {1: "off", 2: "not found", 3: "off"}
    text = messages[-1]
    assert "may still be on" not in text and "power supply" not in text
    assert ("torque off on servos [1, 3] (acknowledged); no reply ever came from servo ID 2 (joint2) on "
            f"{bus.port_name}: nothing to switch off there") in text


def test_a_servo_that_answered_and_was_never_switched_on_is_left_as_it_was(tmp_path, monkeypatch):
    """Servo 2 answers the start-up (ping, model) and falls silent before torque on: its
    torque was never switched on by this run, and it is not "not found"."""
    monkeypatch.setenv("FISHDRAKE_LOCK_DIR", str(tmp_path / "locks"))
    messages = []
    with ServoBusEmulator(ids=(1, 2, 3), baud=1_000_000) as emu:
        bus = TailBus.from_rig(make_rig(emu.device_path, reply_timeout_s=0.1), log=messages.append)
        bus.open(torque=False)
        emu.set_silent(2)
        bus.close()
    assert bus.torque_states() == {1: "off", 2: "not switched on", 3: "off"}
    assert ("torque never switched on by this run on servo ID 2 (joint2), which did not acknowledge a "
            "torque-off: left as it was before the run") in messages[-1]


def test_torque_that_went_on_and_was_not_switched_off_is_named(tmp_path, monkeypatch):
    monkeypatch.setenv("FISHDRAKE_LOCK_DIR", str(tmp_path / "locks"))
    messages = []
    with ServoBusEmulator(ids=(1, 2, 3), baud=1_000_000) as emu:
        bus = start_bus(emu, messages, reply_timeout_s=0.1, bus_watchdog_s=2.0)
        assert bus.cycle([0, 0, 0])
        emu.set_silent(3)
        bus.close()
    assert bus.torque_states() == {1: "off", 2: "off", 3: "may be on"}
    assert "servo ID 3 (joint3) after torque on: their torque may still be on" in messages[-1]


def test_a_hold_up_past_the_watchdog_reads_every_servo_back_before_the_next_goal(tmp_path, monkeypatch):
    """The host stops for longer than the bus watchdog (2 s here): the servos' watchdogs
    trip. The first cycle after it reads each servo back before sending any goal, and
    finds the trip (before: the round-robin check found it up to 9 rows later)."""
    monkeypatch.setenv("FISHDRAKE_LOCK_DIR", str(tmp_path / "locks"))
    with ServoBusEmulator(ids=(1, 2, 3), baud=1_000_000) as emu:
        bus = start_bus(emu, health_check_every=100 // 3, servo_check_max_s=10.0)
        try:
            for _ in range(3):
                assert bus.cycle([0, 0, 0])
            time.sleep(0.5)  # shorter than the watchdog: the next cycle is an ordinary one
            before = len(emu.received)
            assert bus.cycle([0, 0, 0]) and bus.held_up_checks == 0
            assert [raw[7] for raw in list(emu.received)[before:]] == [p.SYNC_WRITE, p.SYNC_READ]
            time.sleep(bus.bus_watchdog_s + 1.5)  # the host held up past the watchdog
            before = len(emu.received)
            with pytest.raises(BusFault, match=r"servo ID 1 \(joint1\): its bus watchdog tripped") as caught:
                bus.cycle([0.2, 0.2, 0.2])
            assert caught.value.kind == "watchdog" and bus.held_up_checks == 1
            sent = [raw[7] for raw in list(emu.received)[before:]]
            assert p.SYNC_WRITE not in sent and sent[:2] == [p.READ, p.READ]  # read back, no goal sent
        finally:
            bus.close()
        assert [emu.table(i, "torque_enable") for i in (1, 2, 3)] == [0, 0, 0]


def test_a_hold_up_without_a_trip_goes_on_after_the_read_back(tmp_path, monkeypatch):
    """Servos that still hold (their watchdog did not trip: it is off in the servo but on
    in the host's record, as after a slow host with a long watchdog) are read back, found
    holding, and the cycle goes on: the check costs reads, not the run."""
    monkeypatch.setenv("FISHDRAKE_LOCK_DIR", str(tmp_path / "locks"))
    with ServoBusEmulator(ids=(1, 2, 3), baud=1_000_000) as emu:
        bus = start_bus(emu, bus_watchdog_s=2.0)
        try:
            assert bus.cycle([0, 0, 0])
            bus.bus_watchdog_s = 0.3  # the host's view: a hold-up of 0.5 s is past it
            with emu.lock:
                for s in emu.servos.values():
                    s.table[98] = 100  # the servos still count 2 s: no trip in 0.5 s
            time.sleep(0.5)
            before = len(emu.received)
            assert bus.cycle([0, 0, 0]) and bus.held_up_checks == 1
            sent = [raw[7] for raw in list(emu.received)[before:]]
            assert sent.index(p.SYNC_WRITE) == 6  # 3 status blocks + 3 watchdog reads first
            assert set(bus.verified_at) == {1, 2, 3}
        finally:
            bus.close()
