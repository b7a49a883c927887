"""Protocol 2.0 packets against the e-Manual's golden examples (docs/hardware.md#crc),
and the real dynamixel_sdk emitting exactly those bytes onto the emulated bus."""

import random

import pytest
from dynamixel_sdk import (COMM_SUCCESS, GroupBulkRead, GroupBulkWrite, GroupSyncRead,
                           GroupSyncWrite, PacketHandler, PortHandler)

from fishdrake.hardware import protocol as p
from fishdrake.hardware.emulator import ServoBusEmulator

from hw_support import PatientPortHandler

# (name, full packet hex incl. CRC, id, instruction, params hex, error or None)
GOLDEN = [
    ("ping_id1", "FF FF FD 00 01 03 00 01 19 4E", 1, p.PING, "", None),
    ("ping_broadcast", "FF FF FD 00 FE 03 00 01 31 42", 0xFE, p.PING, "", None),
    ("ping_status", "FF FF FD 00 01 07 00 55 00 06 04 26 65 5D", 1, p.STATUS, "06 04 26", 0),
    ("read_present_position", "FF FF FD 00 01 07 00 02 84 00 04 00 1D 15", 1, p.READ, "84 00 04 00", None),
    ("read_status", "FF FF FD 00 01 08 00 55 00 A6 00 00 00 8C C0", 1, p.STATUS, "A6 00 00 00", 0),
    ("write_goal_position", "FF FF FD 00 01 09 00 03 74 00 00 02 00 00 CA 89", 1, p.WRITE,
     "74 00 00 02 00 00", None),
    ("empty_status", "FF FF FD 00 01 04 00 55 00 A1 0C", 1, p.STATUS, "", 0),
    ("reg_write", "FF FF FD 00 01 09 00 04 68 00 C8 00 00 00 AE 8E", 1, p.REG_WRITE,
     "68 00 C8 00 00 00", None),
    ("action", "FF FF FD 00 01 03 00 05 02 CE", 1, p.ACTION, "", None),
    ("factory_reset", "FF FF FD 00 01 04 00 06 01 A1 E6", 1, p.FACTORY_RESET, "01", None),
    ("reboot", "FF FF FD 00 01 03 00 08 2F 4E", 1, p.REBOOT, "", None),
    ("clear_multi_turn", "FF FF FD 00 01 08 00 10 01 44 58 4C 22 B1 DC", 1, p.CLEAR,
     "01 44 58 4C 22", None),
    ("sync_read", "FF FF FD 00 FE 09 00 82 84 00 04 00 01 02 CE FA", 0xFE, p.SYNC_READ,
     "84 00 04 00 01 02", None),
    ("sync_write", "FF FF FD 00 FE 11 00 83 74 00 04 00 01 96 00 00 00 02 AA 00 00 00 82 87",
     0xFE, p.SYNC_WRITE, "74 00 04 00 01 96 00 00 00 02 AA 00 00 00", None),
    ("bulk_read", "FF FF FD 00 FE 0D 00 92 01 90 00 02 00 02 92 00 01 00 1A 05", 0xFE, p.BULK_READ,
     "01 90 00 02 00 02 92 00 01 00", None),
    ("bulk_write", "FF FF FD 00 FE 10 00 93 01 20 00 02 00 A0 00 02 1F 00 01 00 50 B7 68", 0xFE,
     p.BULK_WRITE, "01 20 00 02 00 A0 00 02 1F 00 01 00 50", None),
]


def _hex(text):
    return bytes.fromhex(text.replace(" ", ""))


def test_crc_check_value():
    # CRC-16/BUYPASS check value (docs/hardware.md#crc).
    assert p.crc16(b"123456789") == 0xFEE8


def test_crc_agrees_with_sdk_table_on_random_data():
    ph = PacketHandler(2.0)
    rng = random.Random(4)
    for _ in range(200):
        data = bytes(rng.randrange(256) for _ in range(rng.randrange(1, 60)))
        assert p.crc16(data) == ph.updateCRC(0, list(data), len(data))


@pytest.mark.parametrize("name,packet,dxl_id,instruction,params,error", GOLDEN, ids=[g[0] for g in GOLDEN])
def test_golden_packet_encodes_exactly(name, packet, dxl_id, instruction, params, error):
    if instruction == p.STATUS:
        encoded = p.encode_status(dxl_id, error, _hex(params))
    else:
        encoded = p.encode_instruction(dxl_id, instruction, _hex(params))
    assert encoded == _hex(packet)


@pytest.mark.parametrize("name,packet,dxl_id,instruction,params,error", GOLDEN, ids=[g[0] for g in GOLDEN])
def test_golden_packet_decodes_exactly(name, packet, dxl_id, instruction, params, error):
    decoded = p.decode_packet(_hex(packet))
    assert decoded.id == dxl_id
    assert decoded.instruction == instruction
    assert decoded.params == _hex(params)
    assert decoded.error == error


def test_golden_param_builders():
    assert p.sync_read_params(132, 4, [1, 2]) == _hex("84 00 04 00 01 02")
    assert p.sync_write_params(116, 4, {1: 150, 2: 170}) == _hex("74 00 04 00 01 96 00 00 00 02 AA 00 00 00")
    assert p.bulk_read_params([(1, 144, 2), (2, 146, 1)]) == _hex("01 90 00 02 00 02 92 00 01 00")
    assert p.bulk_write_params([(1, 32, 2, 160), (2, 31, 1, 80)]) == _hex("01 20 00 02 00 A0 00 02 1F 00 01 00 50")


def test_byte_stuffing_round_trip_and_length():
    # A WRITE whose data contains FF FF FD: one FD is inserted and LEN grows by one.
    params = _hex("74 00 FF FF FD 00")
    packet = p.encode_instruction(1, p.WRITE, params)
    assert packet[7:7 + 8] == _hex("03 74 00 FF FF FD FD 00")
    assert packet[5] | packet[6] << 8 == 1 + len(params) + 1 + 2
    decoded = p.decode_packet(packet)
    assert decoded.params == params
    # The CRC is over the stuffed bytes.
    assert p.crc16(packet[:-2]) == packet[-2] | packet[-1] << 8


def test_stuffed_status_decodes_to_sdk_value():
    # docs/hardware.md#byte-stuffing: a stuffed status carrying FF FF FD 00 decodes to 0x00FDFFFF.
    status = p.encode_status(1, 0, _hex("FF FF FD 00"))
    assert p.from_bytes(p.decode_packet(status).params) == 0x00FDFFFF


def test_decode_rejects_bad_crc_and_length():
    packet = bytearray(_hex(GOLDEN[0][1]))
    packet[-1] ^= 1
    with pytest.raises(p.ProtocolError, match="CRC"):
        p.decode_packet(packet)
    with pytest.raises(p.ProtocolError, match="LEN"):
        p.decode_packet(_hex(GOLDEN[0][1])[:-1] + b"\x00\x00")


def test_parser_finds_packets_in_noise_and_split_reads():
    parser = p.PacketParser()
    stream = b"\x00\x13\xff" + _hex(GOLDEN[3][1]) + b"\xfd\xfd" + _hex(GOLDEN[5][1])
    found = []
    for k in range(0, len(stream), 5):  # arrives 5 bytes at a time
        found.extend(pkt for pkt, _ in parser.feed(stream[k:k + 5]))
    assert [(f.instruction, f.params) for f in found] == [(p.READ, _hex("84 00 04 00")),
                                                          (p.WRITE, _hex("74 00 00 02 00 00"))]


def test_signed_register_bytes():
    assert p.to_bytes(-100, 4) == _hex("9C FF FF FF")
    assert p.from_bytes(_hex("9C FF FF FF"), signed=True) == -100
    assert p.from_bytes(_hex("9C FF FF FF")) == 4294967196


def test_sdk_sends_the_golden_instruction_bytes():
    """The real dynamixel_sdk, talking to the emulator, puts the golden bytes on the bus."""
    with ServoBusEmulator(ids=(1, 2), baud=1_000_000) as emu:
        port = PortHandler(emu.device_path)
        ph = PacketHandler(2.0)
        assert port.openPort()
        try:
            ph.ping(port, 1)
            ph.broadcastPing(port)
            ph.read4ByteTxRx(port, 1, 132)
            ph.write4ByteTxRx(port, 1, 116, 512)
            ph.regWriteTxRx(port, 1, 104, 4, [0xC8, 0, 0, 0])
            ph.action(port, 1)
            ph.reboot(port, 1)
            ph.clearMultiTurn(port, 1)
            gsr = GroupSyncRead(port, ph, 132, 4)
            gsr.addParam(1)
            gsr.addParam(2)
            gsr.txRxPacket()
            gsw = GroupSyncWrite(port, ph, 116, 4)
            gsw.addParam(1, [150, 0, 0, 0])
            gsw.addParam(2, [170, 0, 0, 0])
            gsw.txPacket()
            gbr = GroupBulkRead(port, ph)
            gbr.addParam(1, 144, 2)
            gbr.addParam(2, 146, 1)
            gbr.txRxPacket()
            gbw = GroupBulkWrite(port, ph)
            gbw.addParam(1, 32, 2, [160, 0])
            gbw.addParam(2, 31, 1, [80])
            gbw.txPacket()
            ph.factoryReset(port, 1, 0x01)
        finally:
            port.closePort()
        sent = [bytes(raw) for raw in emu.received]
    golden = {name: _hex(packet) for name, packet, _, inst, _, _ in GOLDEN if inst != p.STATUS}
    expected = [golden[n] for n in ("ping_id1", "ping_broadcast", "read_present_position",
                                    "write_goal_position", "reg_write", "action", "reboot",
                                    "clear_multi_turn", "sync_read", "sync_write", "bulk_read",
                                    "bulk_write", "factory_reset")]
    assert sent == expected


def test_sdk_decodes_emulator_status_packets():
    with ServoBusEmulator(ids=(1,), baud=1_000_000) as emu:
        port = PatientPortHandler(emu.device_path)
        ph = PacketHandler(2.0)
        assert port.openPort()
        try:
            model, result, error = ph.ping(port, 1)
            assert (model, result, error) == (1020, COMM_SUCCESS, 0)
            value, result, error = ph.read4ByteTxRx(port, 1, 132)
            assert (value, result, error) == (2048, COMM_SUCCESS, 0)
        finally:
            port.closePort()
