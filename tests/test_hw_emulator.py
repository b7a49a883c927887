"""The servo-bus emulator as the real dynamixel_sdk sees it: control-table rules, the
SDK behaviour docs/hardware.md#the-dynamixel-sdk describes, the servo model and the bus timing model."""

import time

import numpy as np
import pytest
from dynamixel_sdk import (COMM_RX_CORRUPT, COMM_RX_TIMEOUT, COMM_SUCCESS, GroupSyncRead,
                           PacketHandler, PortHandler)

from fishdrake import servo
from fishdrake.hardware import control_table as ct
from fishdrake.hardware import protocol as p
from fishdrake.hardware.emulator import ServoBusEmulator

from hw_support import PatientPortHandler, sdk_session


@pytest.fixture
def bus():
    with sdk_session() as session:
        yield session


def test_eeprom_locked_while_torque_on(bus):
    emu, port, ph = bus
    assert ph.write4ByteTxRx(port, 1, 48, 3000) == (COMM_SUCCESS, 0)
    assert ph.write1ByteTxRx(port, 1, 64, 1) == (COMM_SUCCESS, 0)
    assert ph.write4ByteTxRx(port, 1, 48, 2500) == (COMM_SUCCESS, p.ERR_ACCESS)
    assert ph.write1ByteTxRx(port, 1, 11, 1) == (COMM_SUCCESS, p.ERR_ACCESS)
    assert emu.table(1, "max_position_limit") == 3000
    assert ph.write2ByteTxRx(port, 1, 84, 1234) == (COMM_SUCCESS, 0)  # RAM stays writable


def test_write_rules(bus):
    emu, port, ph = bus
    assert ph.write2ByteTxRx(port, 1, 0, 7)[1] == p.ERR_ACCESS  # model number is read-only
    assert ph.write1ByteTxRx(port, 1, 84, 5)[1] == p.ERR_DATA_LENGTH  # 1 byte of a 2-byte gain
    assert ph.write2ByteTxRx(port, 1, 85, 5)[1] == p.ERR_ACCESS  # middle of an item
    # e-Manual protocol 2.0: Data Range Error (0x04) = outside the item's own range,
    # Data Limit Error (0x06) = outside the limit register that bounds it.
    assert ph.write2ByteTxRx(port, 1, 84, 20000)[1] == p.ERR_DATA_RANGE  # gains are 0–16383
    assert ph.write1ByteTxRx(port, 1, 65, 5)[1] == p.ERR_DATA_RANGE  # LED is 0/1
    assert ph.write4ByteTxRx(port, 1, 116, 5000)[1] == p.ERR_DATA_LIMIT  # beyond Max Position Limit
    assert emu.table(1, "position_p_gain") == 800


def test_sdk_quirks_reproduced(bus):
    emu, port, ph = bus
    # An error status without data makes read4ByteTxRx raise IndexError (docs/hardware.md#the-dynamixel-sdk).
    with pytest.raises(IndexError):
        ph.read4ByteTxRx(port, 1, 700)
    port.is_using = False
    # Alert bit reaches a single read but not a sync read.
    emu.inject_hardware_error(2, ct.HW_OVERLOAD)
    value, result, error = ph.read1ByteTxRx(port, 2, 70)
    assert (value, result, error) == (ct.HW_OVERLOAD, COMM_SUCCESS, p.ERR_ALERT)
    gsr = GroupSyncRead(port, ph, 132, 4)
    for i in (1, 2, 3):
        gsr.addParam(i)
    assert gsr.txRxPacket() == COMM_SUCCESS
    # One silent servo fails the whole group.
    emu.set_silent(3)
    t0 = time.perf_counter()
    assert gsr.txRxPacket() == COMM_RX_TIMEOUT
    assert not gsr.isAvailable(1, 132, 4)  # IDs 1 and 2 did answer:
    assert len(list(emu.schedule)[-1][1]) == 2
    # the SDK waited out its whole timeout (34 ms + wire; this port adds its allowance)
    assert time.perf_counter() - t0 >= 0.034 + PatientPortHandler.ALLOWANCE_MS * 1e-3
    emu.corrupt_replies(1)
    assert ph.read4ByteTxRx(port, 1, 132)[1] == COMM_RX_CORRUPT


def test_reboot_clears_hardware_error_and_resets_ram(bus):
    emu, port, ph = bus
    ph.write2ByteTxRx(port, 1, 84, 3000)
    emu.inject_hardware_error(1, ct.HW_ELECTRICAL_SHOCK)
    assert ph.write1ByteTxRx(port, 1, 64, 1) == (COMM_SUCCESS, p.ERR_ALERT)
    assert emu.table(1, "torque_enable") == 0  # cannot be re-enabled before a reboot
    assert ph.reboot(port, 1) == (COMM_SUCCESS, p.ERR_ALERT)  # status sent before rebooting
    assert ph.read1ByteTxRx(port, 1, 70) == (0, COMM_SUCCESS, 0)
    assert emu.table(1, "position_p_gain") == 800


def test_mode_change_resets_gains(bus):
    emu, port, ph = bus
    ph.write2ByteTxRx(port, 3, 84, 3000)
    ph.write2ByteTxRx(port, 3, 80, 250)
    ph.write1ByteTxRx(port, 3, 11, 3)
    assert (emu.table(3, "position_p_gain"), emu.table(3, "position_d_gain")) == (800, 0)


def test_ping_and_broadcast_ping(bus):
    emu, port, ph = bus
    assert ph.ping(port, 2) == (1020, COMM_SUCCESS, 0)
    found, result = ph.broadcastPing(port)
    assert result == COMM_SUCCESS and sorted(found) == [1, 2, 3]
    assert found[1][0] == 1020


def test_watchdog_trips_and_clears(bus):
    emu, port, ph = bus
    ph.write1ByteTxRx(port, 1, 98, 5)  # 100 ms
    ph.write1ByteTxRx(port, 1, 64, 1)
    time.sleep(0.25)
    assert ph.read1ByteTxRx(port, 1, 98)[0] == 0xFF
    assert ph.write4ByteTxRx(port, 1, 116, 2100) == (COMM_SUCCESS, p.ERR_DATA_RANGE)
    assert ph.write1ByteTxRx(port, 1, 98, 0) == (COMM_SUCCESS, 0)
    assert ph.write4ByteTxRx(port, 1, 116, 2100) == (COMM_SUCCESS, 0)


def test_step_response_follows_servo_model():
    """A servo with the thesis's joint-3 gains, on a joint of J = 0.02 kg·m² (slow enough
    to sample), settles on a 0.3 rad step without exceeding the no-load speed, and draws
    current in the direction of the step while it accelerates (PWM saturated: the
    stall current 2.3 A at the start). Judged on the servo model's own steps (its
    trace), so a loaded host sampling the bus sparsely cannot miss the peak; the
    settled position is read through the SDK."""
    with ServoBusEmulator(ids=(3,), baud=1_000_000, inertia_kg_m2=[0.02], damping_nm_s=[0.0]) as emu:
        port = PatientPortHandler(emu.device_path)
        assert port.setBaudRate(1_000_000)
        ph = PacketHandler(2.0)
        assert ph.write2ByteTxRx(port, 3, 84, 3000) == (COMM_SUCCESS, 0)
        assert ph.write2ByteTxRx(port, 3, 80, 250) == (COMM_SUCCESS, 0)
        assert ph.write1ByteTxRx(port, 3, 64, 1) == (COMM_SUCCESS, 0)
        goal = 2048 + round(0.3 / servo.RAD_PER_PULSE)
        with emu.lock:
            emu.servos[3].trace.clear()
        assert ph.write4ByteTxRx(port, 3, 116, goal) == (COMM_SUCCESS, 0)
        # One second of the servo model's own time (however slowly a loaded host runs it).
        start = emu.physics_time_s
        deadline = time.monotonic() + 120.0
        while emu.physics_time_s - start < 1.0 and time.monotonic() < deadline:
            time.sleep(0.01)
        position, result, _ = ph.read4ByteTxRx(port, 3, 132)
        with emu.lock:
            trace = np.array(emu.servos[3].trace)
        port.closePort()
    assert result == COMM_SUCCESS and abs(position - goal) <= 3
    speeds, currents = np.abs(trace[:, 2]), trace[:, 3]
    assert 0.5 < speeds.max() <= servo.NO_LOAD_SPEED_RAD_S
    assert currents.max() > 1.0


def test_reply_timing_follows_baud():
    """A sync read of 3 × 10 bytes takes its wire time: (17 + 3·21) bytes × 10 bits at
    57600 baud = 13.9 ms, plus 3 × 500 µs default return delay. The emulator's schedule
    says exactly that; the host can only measure more (a loaded host, more still)."""
    with ServoBusEmulator(ids=(1, 2, 3), baud=57600) as emu:
        port = PatientPortHandler(emu.device_path)
        assert port.setBaudRate(57600)
        ph = PacketHandler(2.0)
        gsr = GroupSyncRead(port, ph, 126, 10)
        for i in (1, 2, 3):
            gsr.addParam(i)
        times = []
        for _ in range(5):
            t0 = time.perf_counter()
            assert gsr.txRxPacket() == COMM_SUCCESS
            times.append(time.perf_counter() - t0)
        port.closePort()
        schedule = list(emu.schedule)[-5:]
    wire = (17 + 3 * 21) * 10 / 57600 + 3 * 500e-6
    for received_at, due in schedule:
        assert len(due) == 3 and due[-1] - received_at == pytest.approx(wire, abs=1e-9)
    assert min(times) >= wire - 1e-3  # the host cannot beat the wire


def test_wrong_host_baud_gets_no_answer():
    with ServoBusEmulator(ids=(1,), baud=57600) as emu:
        port = PortHandler(emu.device_path)
        assert port.setBaudRate(1_000_000)
        assert PacketHandler(2.0).ping(port, 1)[1] == COMM_RX_TIMEOUT
        port.closePort()


def test_emulate_bus_command_prints_a_working_device_path():
    import signal
    import subprocess
    import sys
    proc = subprocess.Popen([sys.executable, "-m", "fishdrake.cli", "emulate-bus", "--baud", "1000000",
                             "--ids", "1,2"], stdout=subprocess.PIPE, text=True)
    try:
        line = proc.stdout.readline()
        assert line.startswith("servo bus: /dev/")
        path = line.split()[2]
        port = PortHandler(path)
        assert port.setBaudRate(1_000_000)
        assert PacketHandler(2.0).ping(port, 2) == (1020, COMM_SUCCESS, 0)
        port.closePort()
    finally:
        proc.send_signal(signal.SIGINT)
        out, _ = proc.communicate(timeout=10)
    assert proc.returncode == 0 and "emulators stopped" in out


def _raw_exchange(emu, port, data, reply_bytes, timeout_s=5.0):
    """Writes raw bytes to the bus, returns the status packets that come back (parsed
    by our parser) once ``reply_bytes`` have arrived or the timeout passes."""
    port.ser.reset_input_buffer()
    port.ser.write(data)
    got = b""
    deadline = time.monotonic() + timeout_s
    while len(got) < reply_bytes and time.monotonic() < deadline:
        got += port.ser.read(reply_bytes - len(got))
        time.sleep(0.001)
    return [packet for packet, _ in p.PacketParser().feed(got)]


def test_bad_crc_answered_with_crc_error(bus):
    emu, port, ph = bus
    packet = bytearray(p.encode_instruction(1, p.READ, p.u16(132) + p.u16(4)))
    packet[-1] ^= 0xFF
    (status,) = _raw_exchange(emu, port, bytes(packet), 11)
    assert (status.id, status.error, status.params) == (1, p.ERR_CRC, b"")
    broadcast = bytearray(p.encode_instruction(p.BROADCAST_ID, p.PING))
    broadcast[-1] ^= 0xFF
    assert _raw_exchange(emu, port, bytes(broadcast), 1, timeout_s=0.3) == []  # broadcast: no reply


def test_operating_mode_must_be_an_xm430_mode(bus):
    emu, port, ph = bus
    for mode in (2, 6, 17):
        assert ph.write1ByteTxRx(port, 1, 11, mode) == (COMM_SUCCESS, p.ERR_DATA_RANGE)
    assert emu.table(1, "operating_mode") == 3
    for mode in ct.OPERATING_MODES:
        assert ph.write1ByteTxRx(port, 1, 11, mode) == (COMM_SUCCESS, 0)


def test_truncated_packet_does_not_swallow_the_next_ones(bus):
    emu, port, ph = bus
    # A header whose LEN claims 1008 bytes, then ten real PINGs right behind it.
    bogus = p.HEADER + bytes((0x00, 1)) + p.u16(1008) + bytes((p.READ,))
    pings = b"".join(p.encode_instruction(i, p.PING) for i in (1, 2, 3, 1, 2, 3, 1, 2, 3, 1))
    replies = _raw_exchange(emu, port, bogus + pings, 10 * 14)
    assert [r.id for r in replies] == [1, 2, 3, 1, 2, 3, 1, 2, 3, 1]
    assert all(r.error == 0 and p.from_bytes(r.params[:2]) == 1020 for r in replies)


def test_reg_write_and_action(bus):
    emu, port, ph = bus
    assert ph.regWriteTxRx(port, 1, 65, 1, [1]) == (COMM_SUCCESS, 0)
    assert emu.table(1, "led") == 0 and emu.table(1, "registered_instruction") == 1
    # ACTION applies it and is acknowledged (the SDK's action() does not wait for that
    # status, so it is read here: left unread it would meet the next request).
    (status,) = _raw_exchange(emu, port, p.encode_instruction(1, p.ACTION), 11)
    assert (status.id, status.error) == (1, 0)
    assert emu.table(1, "led") == 1 and emu.table(1, "registered_instruction") == 0
    # ACTION with nothing registered is an Instruction Error (e-Manual protocol 2.0).
    (status,) = _raw_exchange(emu, port, p.encode_instruction(1, p.ACTION), 11)
    assert status.error == p.ERR_INSTRUCTION
    # REG_WRITE checks the value at once.
    assert ph.regWriteTxRx(port, 2, 65, 1, [5]) == (COMM_SUCCESS, p.ERR_DATA_RANGE)


def test_delayed_reply_holds_the_bus_behind_it(bus):
    emu, port, ph = bus
    emu.delay_replies(1, 1.0, dxl_id=1)  # past even the patient port's allowance
    # The SDK gives up on the late reply (~34 ms timeout) ...
    assert ph.read4ByteTxRx(port, 1, 132)[1] == COMM_RX_TIMEOUT
    # ... and the reply still comes, before the answer to anything asked later.
    replies = _raw_exchange(emu, port, p.encode_instruction(2, p.PING), 15 + 14)
    assert [(r.id, len(r.params)) for r in replies] == [(1, 4), (2, 3)]
