"""Dynamixel Protocol 2.0: packets, CRC-16 and byte stuffing (no serial port here).

The layer under the device and above the transport, as in DynamixelSDK. The bus
emulator builds and parses every packet with these functions, and the golden-packet
tests check them byte for byte against the e-Manual examples (docs/hardware.md#protocol-20).

Instruction packet::

    FF FF FD 00 | ID | LEN_L LEN_H | INST | P1 … Pn | CRC_L CRC_H      LEN = n + 3

Status packet::

    FF FF FD 00 | ID | LEN_L LEN_H | 55 | ERR | P1 … Pn | CRC_L CRC_H  LEN = n + 4

LEN counts the bytes after it, stuffing included. The CRC (CRC-16/BUYPASS: polynomial
0x8005, init 0, no reflection) covers header through last parameter after stuffing,
and is sent low byte first. Multi-byte fields are little-endian.
"""

from dataclasses import dataclass

HEADER = bytes((0xFF, 0xFF, 0xFD))
RESERVED = 0x00
BROADCAST_ID = 0xFE
MAX_ID = 0xFC  # 252
MAX_LENGTH = 1024  # the SDK's RXPACKET_MAX_LEN for the LEN field

# Instructions (e-Manual protocol2 "Instruction"; DynamixelSDK robotis_def.py).
PING = 0x01
READ = 0x02
WRITE = 0x03
REG_WRITE = 0x04
ACTION = 0x05
FACTORY_RESET = 0x06
REBOOT = 0x08
CLEAR = 0x10
STATUS = 0x55
SYNC_READ = 0x82
SYNC_WRITE = 0x83
FAST_SYNC_READ = 0x8A
BULK_READ = 0x92
BULK_WRITE = 0x93
FAST_BULK_READ = 0x9A

INSTRUCTION_NAMES = {
    PING: "PING", READ: "READ", WRITE: "WRITE", REG_WRITE: "REG_WRITE",
    ACTION: "ACTION", FACTORY_RESET: "FACTORY_RESET", REBOOT: "REBOOT", CLEAR: "CLEAR",
    STATUS: "STATUS", SYNC_READ: "SYNC_READ", SYNC_WRITE: "SYNC_WRITE",
    FAST_SYNC_READ: "FAST_SYNC_READ", BULK_READ: "BULK_READ", BULK_WRITE: "BULK_WRITE",
    FAST_BULK_READ: "FAST_BULK_READ",
}

# Status error byte: bit 7 is the Alert bit, bits 6–0 an error number (docs/hardware.md#status-error-byte).
ERR_ALERT = 0x80
ERR_RESULT_FAIL = 0x01
ERR_INSTRUCTION = 0x02
ERR_CRC = 0x03
ERR_DATA_RANGE = 0x04
ERR_DATA_LENGTH = 0x05
ERR_DATA_LIMIT = 0x06
ERR_ACCESS = 0x07

ERROR_NAMES = {
    ERR_RESULT_FAIL: "Result Fail",
    ERR_INSTRUCTION: "Instruction Error",
    ERR_CRC: "CRC Error",
    ERR_DATA_RANGE: "Data Range Error",
    ERR_DATA_LENGTH: "Data Length Error",
    ERR_DATA_LIMIT: "Data Limit Error",
    ERR_ACCESS: "Access Error",
}


class ProtocolError(ValueError):
    """A byte string that is not a valid Protocol 2.0 packet."""


def _crc_table():
    table = []
    for i in range(256):
        crc = i << 8
        for _ in range(8):
            crc = ((crc << 1) ^ 0x8005) if crc & 0x8000 else (crc << 1)
        table.append(crc & 0xFFFF)
    return tuple(table)


_CRC_TABLE = _crc_table()


def crc16(data, crc=0):
    """CRC-16/BUYPASS of ``data`` (polynomial 0x8005, init 0, unreflected)."""
    for b in data:
        crc = ((crc << 8) ^ _CRC_TABLE[((crc >> 8) ^ b) & 0xFF]) & 0xFFFF
    return crc


def add_stuffing(body):
    """Inserts an extra 0xFD after every FF FF FD in ``body`` (INST … last param)."""
    body = bytes(body)
    out = bytearray()
    for i, b in enumerate(body):
        out.append(b)
        if b == 0xFD and i >= 2 and body[i - 2] == 0xFF and body[i - 1] == 0xFF:
            out.append(0xFD)
    return bytes(out)


def remove_stuffing(body):
    """Drops the stuffing 0xFD from every FF FF FD FD in ``body``."""
    body = bytes(body)
    out = bytearray()
    i = 0
    while i < len(body):
        out.append(body[i])
        if (body[i] == 0xFD and i >= 2 and body[i - 2] == 0xFF and body[i - 1] == 0xFF
                and i + 1 < len(body) and body[i + 1] == 0xFD):
            i += 1  # skip the stuffing byte
        i += 1
    return bytes(out)


def _frame(dxl_id, body):
    if not 0 <= dxl_id <= 0xFE or dxl_id in (0xFD,):
        raise ProtocolError(f"packet ID {dxl_id!r} is not valid: use 0–252 or 254 (broadcast)")
    stuffed = add_stuffing(body)
    length = len(stuffed) + 2
    if length > MAX_LENGTH:
        raise ProtocolError(f"packet LEN {length} exceeds the maximum {MAX_LENGTH}")
    head = HEADER + bytes((RESERVED, dxl_id, length & 0xFF, length >> 8))
    crc = crc16(head + stuffed)
    return head + stuffed + bytes((crc & 0xFF, crc >> 8))


def encode_instruction(dxl_id, instruction, params=b""):
    """The bytes of an instruction packet (stuffed, with CRC)."""
    return _frame(dxl_id, bytes((instruction,)) + bytes(params))


def encode_status(dxl_id, error=0, params=b""):
    """The bytes of a status packet with error byte ``error``."""
    return _frame(dxl_id, bytes((STATUS, error)) + bytes(params))


@dataclass(frozen=True)
class Packet:
    """A decoded packet. For a status packet ``instruction`` is STATUS and ``error`` is
    the error byte; ``params`` are unstuffed."""

    id: int
    instruction: int
    params: bytes
    error: int | None = None

    @property
    def is_status(self):
        return self.instruction == STATUS


def decode_packet(data):
    """Decodes exactly one packet from ``data``: checks header, reserved byte, LEN and
    CRC (over the stuffed bytes), then removes the stuffing."""
    data = bytes(data)
    if len(data) < 10 or data[:3] != HEADER:
        raise ProtocolError(f"not a Protocol 2.0 packet (no FF FF FD header): {data.hex(' ')}")
    if data[3] != RESERVED:
        raise ProtocolError(f"reserved byte is 0x{data[3]:02X}, must be 0x00")
    length = data[5] | (data[6] << 8)
    if len(data) != 7 + length:
        raise ProtocolError(f"LEN field says {length} bytes follow, got {len(data) - 7}")
    crc = data[-2] | (data[-1] << 8)
    if crc16(data[:-2]) != crc:
        raise ProtocolError(f"CRC mismatch: packet has 0x{crc:04X}, bytes give 0x{crc16(data[:-2]):04X}")
    body = remove_stuffing(data[7:-2])
    instruction = body[0]
    if instruction == STATUS:
        if len(body) < 2:
            raise ProtocolError("status packet without an error byte")
        return Packet(data[4], STATUS, body[2:], body[1])
    return Packet(data[4], instruction, body[1:])


class PacketParser:
    """Splits a byte stream into packets. Bytes that are not a packet (noise, a packet
    with a bad CRC) are skipped, and counted in ``rejected``."""

    def __init__(self):
        self._buffer = bytearray()
        self.rejected = 0  # packets or byte runs thrown away

    def feed(self, data, report_bad_crc=False):
        """Adds bytes; returns the list of complete, valid packets, each as
        (Packet, raw bytes). With ``report_bad_crc``, a complete frame whose CRC is
        wrong is returned as (None, raw bytes) and dropped whole (a servo reads LEN
        bytes, then checks the CRC); otherwise its first byte is dropped and the search
        resumes."""
        self._buffer.extend(data)
        packets = []
        while True:
            start = self._find_header()
            if start < 0:
                # keep a possible partial header at the end
                keep = 0
                for k in (3, 2, 1):
                    if self._buffer[-k:] == HEADER[:k]:
                        keep = k
                        break
                if len(self._buffer) > keep:
                    self.rejected += 1 if any(self._buffer[:len(self._buffer) - keep]) else 0
                del self._buffer[:len(self._buffer) - keep]
                return packets
            if start > 0:
                del self._buffer[:start]
                self.rejected += 1
            if len(self._buffer) < 7:
                return packets
            length = self._buffer[5] | (self._buffer[6] << 8)
            if self._buffer[3] != RESERVED or length > MAX_LENGTH or length < 3:
                del self._buffer[:1]
                self.rejected += 1
                continue
            if len(self._buffer) < 7 + length:
                return packets
            raw = bytes(self._buffer[:7 + length])
            try:
                packets.append((decode_packet(raw), raw))
                del self._buffer[:7 + length]
            except ProtocolError:
                self.rejected += 1
                if report_bad_crc and crc16(raw[:-2]) != (raw[-2] | (raw[-1] << 8)):
                    packets.append((None, raw))
                    del self._buffer[:7 + length]
                else:
                    del self._buffer[:1]

    @property
    def pending(self):
        """Bytes held while waiting for the rest of a packet."""
        return len(self._buffer)

    def drop_partial(self):
        """Gives up on a packet that stopped arriving (a servo's receive timeout): drops
        its first byte and returns whatever packets the rest of the buffer holds."""
        if self._buffer:
            del self._buffer[:1]
            self.rejected += 1
        return self.feed(b"", report_bad_crc=True)

    def _find_header(self):
        i = 0
        while True:
            i = self._buffer.find(HEADER, i)
            if i < 0:
                return -1
            # FF FF FD FD is stuffing inside a packet, not a header
            if i + 3 < len(self._buffer) and self._buffer[i + 3] == 0xFD:
                i += 1
                continue
            return i


def u16(value):
    """``value``'s low 16 bits as 2 little-endian bytes."""
    return bytes((value & 0xFF, (value >> 8) & 0xFF))


def to_bytes(value, size):
    """Little-endian two's-complement bytes of an integer register value."""
    return int(value).to_bytes(size, "little", signed=value < 0)


def from_bytes(data, signed=False):
    """The integer of little-endian ``data`` (Protocol 2.0's byte order), ``signed`` as two's
    complement."""
    return int.from_bytes(bytes(data), "little", signed=signed)


def sync_read_params(address, size, ids):
    """The parameters of a Sync Read instruction: start address and data size (each 2 bytes,
    little-endian), then the servo IDs."""
    return u16(address) + u16(size) + bytes(ids)


def sync_write_params(address, size, data_by_id):
    """``data_by_id``: {id: int value or bytes of length ``size``}."""
    out = bytearray(u16(address) + u16(size))
    for dxl_id, data in data_by_id.items():
        out.append(dxl_id)
        out.extend(data if isinstance(data, (bytes, bytearray)) else to_bytes(data, size))
    return bytes(out)


def bulk_read_params(requests):
    """``requests``: [(id, address, size), …]."""
    out = bytearray()
    for dxl_id, address, size in requests:
        out.append(dxl_id)
        out.extend(u16(address) + u16(size))
    return bytes(out)


def bulk_write_params(writes):
    """``writes``: [(id, address, size, value or bytes), …]."""
    out = bytearray()
    for dxl_id, address, size, data in writes:
        out.append(dxl_id)
        out.extend(u16(address) + u16(size))
        out.extend(data if isinstance(data, (bytes, bytearray)) else to_bytes(data, size))
    return bytes(out)


def describe_error(error):
    """Human-readable text of a status error byte, e.g. 'Alert + Access Error'."""
    parts = []
    if error & ERR_ALERT:
        parts.append("Alert (hardware error, see Hardware Error Status)")
    number = error & 0x7F
    if number:
        parts.append(ERROR_NAMES.get(number, f"unknown error number {number}"))
    return " + ".join(parts) if parts else "no error"
