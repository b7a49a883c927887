"""The device layer (TailBus) through the real dynamixel_sdk against the emulated bus:
start-up order and the control table it leaves, unit and signed conversions, and the
documented reaction to each injected fault."""

import time

import numpy as np
import pytest

from fishdrake.hardware import control_table as ct
from fishdrake.hardware.device import BusFault, TailBus, decode_present_block, goal_pulses, to_signed
from fishdrake.hardware.rig import RigConfig, validate_rig

from hw_support import FAST_BAUD, ServoBusEmulator, make_rig, start_bus

RAD_PER_PULSE = 2 * np.pi / 4096


@pytest.fixture
def emu():
    with ServoBusEmulator(ids=(1, 2, 3), baud=FAST_BAUD) as e:
        yield e


def _wait_for_table(emu, dxl_id, name, value, timeout_s=60.0):
    """Bounded wait for the emulator thread (it may be starved on a loaded machine)."""
    deadline = time.monotonic() + timeout_s
    while emu.table(dxl_id, name) != value:
        assert time.monotonic() < deadline, f"servo {dxl_id} {name} never became {value}"
        time.sleep(0.005)


def _writes_by_servo(emu):
    out = {}
    for _, dxl_id, address, _ in emu.writes:
        out.setdefault(dxl_id, []).append(address)
    return out


def test_startup_writes_gains_after_mode_and_table_holds_them(emu):
    bus = start_bus(emu)
    try:
        order = _writes_by_servo(emu)
        for dxl_id in (1, 2, 3):
            seq = order[dxl_id]
            assert seq[0] == 64 and seq[-1] == 64  # torque off first, torque on last
            mode_at = seq.index(11)
            for gain_address in (80, 82, 84):
                assert seq.index(gain_address) > mode_at
            assert seq.index(48) > mode_at and seq.index(9) > mode_at and seq.index(98) > mode_at
        # thesis Table 3.3
        expected_gains = {1: (800, 0, 0), 2: (800, 0, 0), 3: (3000, 0, 250)}
        for dxl_id, (pg, ig, dg) in expected_gains.items():
            assert emu.table(dxl_id, "position_p_gain") == pg
            assert emu.table(dxl_id, "position_i_gain") == ig
            assert emu.table(dxl_id, "position_d_gain") == dg
            assert emu.table(dxl_id, "operating_mode") == 3
            # ±1.0472 rad = 2048 ± 682.67 pulses → [1366, 2730] inside the limits
            assert emu.table(dxl_id, "min_position_limit") == 1366
            assert emu.table(dxl_id, "max_position_limit") == 2730
            assert emu.table(dxl_id, "return_delay_time") == 0
            assert emu.table(dxl_id, "bus_watchdog") == 100  # 2 s / 20 ms, armed ...
            assert emu.table(dxl_id, "torque_enable") == 1
            # ... before torque went on: no moment with torque and without a watchdog
            writes = [(a, d) for _, i, a, d in emu.writes if i == dxl_id]
            torque_on = writes.index((64, b"\x01"))
            assert (98, b"\x64") in writes[:torque_on] and (98, b"\x00") not in writes[torque_on:]
            # the servo-side limits the rig relies on, from the rig file (factory defaults)
            assert (emu.table(dxl_id, "shutdown"), emu.table(dxl_id, "pwm_limit"),
                    emu.table(dxl_id, "current_limit")) == (52, 885, 1193)
            assert {63, 36, 38} <= set(seq[:seq.index(64, 1)])  # written while torque was off
        assert bus.cycle([0, 0, 0])
    finally:
        bus.close()
    assert [emu.table(i, "torque_enable") for i in (1, 2, 3)] == [0, 0, 0]
    assert bus.port.is_using is False and not bus.is_open


def test_goal_positions_are_converted_and_clamped(emu):
    bus = start_bus(emu)
    try:
        assert bus.cycle([0.5, -0.3, 3.0])
        # 0.5/1.5340e-3 = 325.9 → 2374; −0.3 → 2048 − 195.6 = 1852; 3.0 rad clamped to 2730
        assert [emu.table(i, "goal_position") for i in (1, 2, 3)] == [2374, 1852, 2730]
        np.testing.assert_allclose(bus.commanded, (np.array([2374, 1852, 2730]) - 2048) * RAD_PER_PULSE)
        t_end = time.monotonic() + 0.6
        while time.monotonic() < t_end:
            bus.cycle([0.5, -0.3, 3.0])
            time.sleep(0.005)
        np.testing.assert_allclose(bus.position, bus.commanded, atol=np.deg2rad(1.0))
        np.testing.assert_allclose(bus.position, emu.angles_rad(), atol=2 * RAD_PER_PULSE + 0.02)
    finally:
        bus.close()


def test_signed_conversions_by_hand():
    assert to_signed(4294967196, 32) == -100
    assert to_signed(65436, 16) == -100
    assert to_signed(100, 16) == 100
    # current −100 (2.69 mA), velocity −3 (0.229 rpm), position 1000 pulses
    block = bytes.fromhex("9CFF" "FDFFFFFF" "E8030000")
    current, velocity, position = decode_present_block(block)
    assert current == pytest.approx(-0.269)
    assert velocity == pytest.approx(-3 * 0.229 * 2 * np.pi / 60)
    assert position == pytest.approx((1000 - 2048) * 2 * np.pi / 4096)
    pulses, commanded = goal_pulses([0.0, np.pi / 2], [-1, -1], [1, 2])
    assert pulses.tolist() == [2048, 3072]


def test_negative_present_values_read_signed_through_the_sdk(emu):
    bus = start_bus(emu)
    try:
        bus._write(3, "torque_enable", 0)  # torque off: position is a continuous signed count
        with emu.lock:
            emu.servos[3].theta = -3.5  # 2048 − 2281.7 = −234 pulses
            emu.servos[3].omega = -1.0
            start = emu.physics_time_s
        deadline = time.monotonic() + 60.0  # a few physics steps, on the emulator's clock
        while emu.physics_time_s - start < 0.005 and time.monotonic() < deadline:
            time.sleep(0.001)
        with emu.lock:
            expected = emu.servos[3].item("present_position")
        assert expected < 0
        assert bus.cycle([0, 0, 0])
        assert bus.position[2] == pytest.approx((expected - 2048) * RAD_PER_PULSE, abs=0.05)
        assert bus.velocity[2] < 0
    finally:
        bus.close()


def test_baud_28800_refused_before_port_opened(emu):
    with pytest.raises(ValueError, match=r"28800.*9600, 57600, 115200, 1000000, 2000000, 3000000, 4000000"):
        TailBus.from_rig(make_rig(emu.device_path, baud=28800))
    with pytest.raises(ValueError, match="28800"):
        validate_rig(RigConfig(port=emu.device_path, baud=28800))
    assert len(emu.received) == 0


def test_missing_id_refused_before_any_write(emu):
    rig = make_rig(emu.device_path)
    rig.joints[2].id = 4
    bus = TailBus.from_rig(rig, log=None)
    with pytest.raises(BusFault, match=r"servo ID 4 \(joint3\) did not answer ping") as info:
        bus.open()
    assert info.value.servo_ids == (4,)
    # nothing but the safety torque-off reached the servos that are there
    assert {(i, a, d) for _, i, a, d in emu.writes} <= {(1, 64, b"\x00"), (2, 64, b"\x00"), (3, 64, b"\x00")}
    assert bus.port.is_using is False and not bus.is_open


def test_wrong_model_number_refused(emu):
    with emu.lock:
        emu.servos[2].set_item("model_number", 1030)  # XM430-W210
    with pytest.raises(BusFault, match=r"servo ID 2 \(joint2\) reports model number 1030; expected 1020"):
        start_bus(emu)
    assert all(a == 64 and d == b"\x00" for _, _, a, d in emu.writes)


def test_dropped_replies_are_retried_then_recovered(emu):
    bus = start_bus(emu)
    try:
        assert bus.cycle([0.1, 0.1, 0.1])  # the first cycle arms the watchdog
        retries_before = bus.retries
        emu.drop_replies(2, dxl_id=2)
        assert bus.cycle([0.1, 0.1, 0.1])  # attempt 1 and 2 lose ID 2's reply, attempt 3 works
        assert bus.retries - retries_before == 2 and bus.failed_cycles == 0
        assert bus.cycle([0.1, 0.1, 0.1])
    finally:
        bus.close()


def test_corrupt_crc_is_retried_then_recovered(emu):
    bus = start_bus(emu)
    try:
        assert bus.cycle([0.0, 0.0, 0.0])  # the first cycle arms the watchdog
        retries_before = bus.retries
        emu.corrupt_replies(1, dxl_id=1)
        assert bus.cycle([0.0, 0.0, 0.0])
        assert bus.retries - retries_before == 1 and bus.failed_cycles == 0
    finally:
        bus.close()


def test_transient_outage_within_budget_recovers(emu):
    bus = start_bus(emu, error_budget_s=10.0)  # 3 failing cycles take 4.5 s of timeouts
    try:
        assert bus.cycle([0, 0, 0])  # the first cycle arms the watchdog
        emu.drop_replies(3 * 3, dxl_id=3)  # three whole cycles fail (3 attempts each)
        fresh = [bus.cycle([0, 0, 0]) for _ in range(4)]
        assert fresh == [False, False, False, True]
        assert bus.failed_cycles == 3
    finally:
        bus.close()


def test_silent_servo_past_budget_is_fatal_and_named(emu):
    messages = []
    bus = start_bus(emu, messages)
    try:
        assert bus.cycle([0, 0, 0])
        emu.set_silent(3)
        with pytest.raises(BusFault, match=r"not answering: servo ID 3 \(joint3\)") as info:
            for _ in range(50):
                bus.cycle([0, 0, 0])
        assert info.value.servo_ids == (3,)
    finally:
        bus.close()
    assert emu.table(1, "torque_enable") == 0 and emu.table(2, "torque_enable") == 0
    assert bus.port.is_using is False
    assert "NOT acknowledged by servo ID 3" in messages[-1]


def test_hardware_error_is_decoded_and_named(emu):
    bus = start_bus(emu)
    try:
        emu.inject_hardware_error(2, ct.HW_OVERLOAD | ct.HW_OVERHEATING)
        with pytest.raises(BusFault, match=r"servo ID 2 \(joint2\) reports a hardware error: "
                                           r"Overheating Error, Overload Error") as info:
            for _ in range(10):
                bus.cycle([0, 0, 0])
        assert info.value.servo_ids == (2,)
    finally:
        acknowledged = bus.close()
    assert acknowledged == [1, 2, 3]
    assert [emu.table(i, "torque_enable") for i in (1, 2, 3)] == [0, 0, 0]


def test_hardware_error_at_startup_refused(emu):
    emu.inject_hardware_error(1, ct.HW_MOTOR_ENCODER)
    with pytest.raises(BusFault, match=r"servo ID 1 \(joint1\) has a hardware error: Motor Encoder Error"):
        start_bus(emu)


def test_bus_vanishing_is_fatal_and_port_released(emu):
    bus = start_bus(emu)
    try:
        assert bus.cycle([0, 0, 0])
        emu.vanish()
        time.sleep(0.02)
        with pytest.raises(BusFault, match="failed during"):
            for _ in range(5):
                bus.cycle([0, 0, 0])
    finally:
        t0 = time.monotonic()
        bus.close()
        assert time.monotonic() - t0 < 1.0
    assert bus.port.is_using is False and not bus.is_open


def test_ctrl_c_mid_transaction_releases_port_and_torque(emu):
    bus = start_bus(emu)
    real_read = bus.port.readPort
    calls = {"n": 0}

    def interrupted_read(length):
        calls["n"] += 1
        if calls["n"] == 1:
            raise KeyboardInterrupt
        return real_read(length)

    with pytest.raises(KeyboardInterrupt):
        with bus:
            bus.port.readPort = interrupted_read
            bus.cycle([0, 0, 0])
    assert bus.port.is_using is False and not bus.is_open
    assert [emu.table(i, "torque_enable") for i in (1, 2, 3)] == [0, 0, 0]


def test_startup_clears_a_tripped_watchdog(emu):
    bus = start_bus(emu, bus_watchdog_s=0.2)
    assert emu.table(1, "bus_watchdog") == 10  # armed with torque on
    assert bus.cycle([0, 0, 0])
    time.sleep(0.35)  # host silent past the 0.2 s watchdog
    _wait_for_table(emu, 1, "bus_watchdog", 0xFF)
    value, error = bus.read_item(1, "bus_watchdog")
    assert value == 0xFF
    bus.close()
    before = len(emu.writes)
    bus = start_bus(emu, bus_watchdog_s=0.2)
    try:
        watchdog_writes = [d for _, i, a, d in list(emu.writes)[before:] if i == 1 and a == 98]
        assert watchdog_writes == [b"\x00", b"\x0a"]  # the trip cleared by start-up, then armed
        assert bus.cycle([0.2, 0, 0])
        assert emu.table(1, "bus_watchdog") == 10
        assert emu.table(1, "goal_position") == 2048 + round(0.2 / RAD_PER_PULSE)
    finally:
        bus.close()


def _hold_still(bus, emu, angles):
    """The emulator's servo model frozen (torque stays on: a limp servo is a fault) and
    the servos parked at ``angles``, so the emulator's table is the truth a fresh
    reading must show."""
    with emu.lock:
        emu.frozen = True
        for dxl_id, angle in zip((1, 2, 3), angles):
            emu.servos[dxl_id].theta, emu.servos[dxl_id].omega = angle, 0.0


def test_late_reply_is_not_taken_for_the_next_one(emu):
    # A reply 0.6 s late: past the 0.45 s reply timeout, so the cycle's first attempt fails.
    bus = start_bus(emu)
    try:
        _hold_still(bus, emu, (0.1, 0.3, 0.2))

        def move_servo_2():  # right after the late reply is built: it carries 0.3 rad
            emu.servos[2].theta = -0.3

        emu.delay_replies(1, 0.6, dxl_id=2, then=move_servo_2)
        stale_before = bus.stale_replies
        assert bus.cycle([0, 0, 0])
        assert bus.retries >= 1 and bus.stale_replies > stale_before  # the late reply was thrown away
        np.testing.assert_allclose(bus.position, [0.1, -0.3, 0.2], atol=RAD_PER_PULSE)
        assert bus.cycle([0, 0, 0])
        np.testing.assert_allclose(bus.position, [0.1, -0.3, 0.2], atol=RAD_PER_PULSE)
    finally:
        bus.close()
    assert [emu.table(i, "torque_enable") for i in (1, 2, 3)] == [0, 0, 0]


def test_late_replies_never_give_stale_readings_or_false_faults(emu):
    """Late replies on every kind of request (sync read, the Hardware Error Status
    health check, which once read a stale 10-byte block as an error status): every
    fresh reading equals the emulator's present angles, and no fault is raised."""
    bus = start_bus(emu, health_check_every=1, error_budget_s=10.0)
    try:
        angles = [0.1, 0.3, 0.2]
        _hold_still(bus, emu, angles)
        fresh_count = 0
        for k in range(6):
            dxl_id = 1 + k % 3
            new_angle = 0.05 * (k + 1) * (-1) ** k

            def move(dxl_id=dxl_id, new_angle=new_angle):
                emu.servos[dxl_id].theta = new_angle
                angles[dxl_id - 1] = new_angle

            emu.delay_replies(1, 0.6, dxl_id=dxl_id, then=move)
            if bus.cycle([0, 0, 0]):
                fresh_count += 1
                np.testing.assert_allclose(bus.position, angles, atol=RAD_PER_PULSE)
        assert bus.cycle([0, 0, 0])
        np.testing.assert_allclose(bus.position, angles, atol=RAD_PER_PULSE)
        assert fresh_count >= 1 and bus.stale_replies >= 1
    finally:
        bus.close()
    assert [emu.table(i, "torque_enable") for i in (1, 2, 3)] == [0, 0, 0]


def test_alert_bit_in_a_sync_read_is_noticed_on_that_cycle(emu):
    bus = start_bus(emu, health_check_every=1000)  # no polling: only the Alert bit can tell
    try:
        assert bus.cycle([0, 0, 0])
        emu.inject_hardware_error(3, ct.HW_ELECTRICAL_SHOCK)
        with pytest.raises(BusFault, match=r"servo ID 3 \(joint3\) reports a hardware error: "
                                           r"Electrical Shock Error \(Hardware Error Status = 0x10, read twice\)"):
            bus.cycle([0, 0, 0])
    finally:
        bus.close()


def test_alert_bit_without_a_confirmed_error_is_not_fatal(emu):
    messages = []
    bus = start_bus(emu, messages, health_check_every=1000)
    try:
        assert bus.cycle([0, 0, 0])
        # One status packet with the Alert bit, while the servo's Hardware Error Status
        # stays 0 (a bit flipped on the wire whose CRC still matched, say).
        with emu.lock:
            emu.servos[2].table[70] = ct.HW_OVERLOAD

        def clear():
            emu.servos[2].table[70] = 0

        emu.delay_replies(1, 0.0, dxl_id=2, then=clear)
        assert bus.cycle([0, 0, 0])  # the reply carries the Alert bit; the table no longer does
        assert bus.cycle([0, 0, 0])
    finally:
        bus.close()
    assert any("Alert bit seen but Hardware Error Status is not confirmed" in m for m in messages)


def test_tripped_watchdog_mid_run_is_a_named_fault(emu):
    bus = start_bus(emu, health_check_every=1, bus_watchdog_s=0.2)
    try:
        assert bus.cycle([0.1, 0.1, 0.1])
        time.sleep(0.35)  # the host silent for longer than the 0.2 s watchdog
        for dxl_id in (1, 2, 3):  # the servos stopped ...
            _wait_for_table(emu, dxl_id, "bus_watchdog", 0xFF)
        with pytest.raises(BusFault, match=r"servo ID \d \(joint\d\): its bus watchdog tripped .* more than 0.2 s"):
            for _ in range(3):  # ... and each one's health check finds it
                bus.cycle([0.3, 0.3, 0.3])
    finally:
        bus.close()
    assert [emu.table(i, "torque_enable") for i in (1, 2, 3)] == [0, 0, 0]
