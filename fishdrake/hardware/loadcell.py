"""The thrust load cell: an HX711 read by an Arduino Uno that streams over USB serial.

Line protocol of ``hw/hx711_loadcell/hx711_loadcell.ino`` (one line per conversion,
10 SPS with the RATE pin low; docs/hardware.md#load-cell-stream)::

    fishdrake-hx711 ready gain=128 protocol=2     (banner, after each reset)
    HX711,<seq>,<raw>,<CC>                        (protocol 2)

``seq`` counts conversions 0–65535 and wraps (from 0 after each reset); ``raw`` is the
24-bit two's-complement reading, decimal; ``CC`` is the CRC-8 (polynomial 0x07, initial
0, ``crc8``) of the text before its comma, two upper-case hex digits. A line whose CRC
does not match is rejected (lost bytes joining two lines no longer pass as one large
reading) and a gap in ``seq`` counts the lines lost. The older sketch's lines
``HX711,<raw>`` (protocol 1) are still read, with a warning (no integrity check), but
only from a stream that has sent no protocol-2 line (nor the protocol-2 banner): once
one was seen, an old-format line is a bad line (counted, flagged ``cell_bad_line``, never a
reading), since lost bytes joining two protocol-2 lines can leave an ``HX711,<digits>``
line; ``DOWNGRADE_LINES`` such lines in a row with no good line between are a downgrade
(the stream itself fell back to the unchecked format), flagged ``cell_downgrade`` and a
fault under ``stall_action: stop``.

The prefix makes a partial line (the Uno resets on port open; a USB hiccup drops bytes)
fail to parse instead of yielding a wrong number. ``LoadCellReader`` timestamps each
sample on the host when its line arrives (the HX711's internal oscillator is not exactly
10 Hz), skips the banner and any garbage, and converts counts to newtons with a
``LoadCellCalibration``:

    F = sign · (raw − offset) / counts_per_newton          [N]

``calibrate`` fits raw = offset + k·m·g by least squares over known masses (the thesis
used 6.5 g and 4 g, plus the empty pan) and reports the RMS residual in newtons.

Health (``LoadCellMonitor``, once per control cycle): the age of the newest reading;
a stall (no reading for ``stall_s``), a disconnect (the port failed), the HX711's
saturation codes 8388607 / −8388608 (out of range: logged as NaN, not ±83 N), and
implausible jumps (a reading more than ``max_jump_counts`` from the last good one,
not confirmed by the next, is rejected) are flagged per row and counted.
``LoadCellEmulator`` streams such lines on a pty for dry runs and tests, and can
stall, disconnect, join two lines (lost bytes) and saturate.
"""

import collections
import math
import os
import re
import threading
import time
from dataclasses import dataclass

import numpy as np
import serial

G = 9.80665  # standard gravity [m/s²]
LINE = re.compile(r"^HX711,(-?\d{1,8})$")  # protocol 1 (no integrity)
LINE_V2 = re.compile(r"^(HX711,(\d{1,5}),(-?\d{1,8})),([0-9A-F]{2})$")
RAW_MIN, RAW_MAX = -0x800000, 0x7FFFFF
SATURATED = (RAW_MIN, RAW_MAX)  # the HX711's out-of-range codes
SEQ_MODULO = 65536
BANNER = "fishdrake-hx711 ready gain=128 protocol=2"
BANNER_PREFIX = "fishdrake-hx711"
# Old-format lines in a row, after protocol-2 lines, that make a downgrade (choice): one
# is what a joined pair of lines can leave now and then; three with no good line between
# are the stream's own format.
DOWNGRADE_LINES = 3


def crc8(data):
    """CRC-8, polynomial x⁸ + x² + x + 1 (0x07), initial 0, no reflection: the sketch's."""
    crc = 0
    for byte in data:
        crc ^= byte
        for _ in range(8):
            crc = ((crc << 1) ^ 0x07) & 0xFF if crc & 0x80 else (crc << 1) & 0xFF
    return crc


def format_line(seq, raw):
    """A protocol-2 sample line (without the line end)."""
    body = f"HX711,{seq % SEQ_MODULO},{raw}"
    return f"{body},{crc8(body.encode('ascii')):02X}"


def parse_sample(line):
    """(kind, raw, seq) of one line: kind "ok" (protocol 2, CRC good), "old" (protocol 1),
    "checksum" (protocol-2 shape, CRC wrong), "range" (beyond 24 bits), "banner", or
    "garbled" (anything else, raw and seq None)."""
    if isinstance(line, (bytes, bytearray)):
        line = line.decode("ascii", errors="replace")
    text = line.strip()
    if text.startswith(BANNER_PREFIX):
        return "banner", None, None
    match = LINE_V2.match(text)
    if match:
        body, seq, raw, crc = match.group(1), int(match.group(2)), int(match.group(3)), int(match.group(4), 16)
        if crc8(body.encode("ascii")) != crc or seq >= SEQ_MODULO:
            return "checksum", None, None
        return ("ok" if RAW_MIN <= raw <= RAW_MAX else "range"), raw, seq
    match = LINE.match(text)
    if match:
        raw = int(match.group(1))
        return ("old" if RAW_MIN <= raw <= RAW_MAX else "range"), raw, None
    return "garbled", None, None


def parse_line(line):
    """The raw count of a sample line (either protocol, CRC checked), or None for a
    banner, partial, corrupt or garbage line."""
    kind, raw, _ = parse_sample(line)
    return raw if kind in ("ok", "old") else None


@dataclass(frozen=True)
class LoadCellCalibration:
    """The load cell's linear calibration: force [N] = sign·(raw − offset_counts)/counts_per_newton,
    with the fit's RMS residual [N]."""
    offset_counts: float  # raw reading at zero load [counts]
    counts_per_newton: float  # [counts/N]
    residual_n: float = math.nan  # RMS fit residual [N]
    sign: float = 1.0

    def newtons(self, raw):
        """Raw HX711 counts to force [N]; raises ``ValueError`` when the cell is not calibrated
        (counts_per_newton 0)."""
        if not self.counts_per_newton:
            raise ValueError("the load cell is not calibrated (counts_per_newton = 0); run calibrate()")
        return self.sign * (np.asarray(raw, dtype=float) - self.offset_counts) / self.counts_per_newton

    @classmethod
    def from_config(cls, config):
        """The calibration held in a rig file's ``load_cell`` section."""
        return cls(config.offset_counts, config.counts_per_newton, config.residual_n, config.thrust_sign)

    def to_config(self, config):
        """Returns a copy of a LoadCellConfig holding this calibration."""
        import dataclasses
        return dataclasses.replace(config, offset_counts=float(self.offset_counts),
                                   counts_per_newton=float(self.counts_per_newton),
                                   residual_n=float(self.residual_n), thrust_sign=float(self.sign))


def calibrate(masses_g, raw_means, sign=1.0):
    """Least-squares fit of raw = offset + k·(m·g) over known masses [g] (include 0 g
    for the tare). Two points give an exact fit (residual 0); three or more report the
    RMS residual [N]."""
    masses_g = np.asarray(masses_g, dtype=float)
    raw = np.asarray(raw_means, dtype=float)
    if masses_g.shape != raw.shape or masses_g.size < 2:
        raise ValueError(f"calibration needs ≥ 2 (mass, reading) pairs of equal count; got "
                         f"{masses_g.size} masses and {raw.size} readings")
    if np.ptp(masses_g) <= 0:
        raise ValueError(f"calibration masses {masses_g.tolist()} g must differ")
    force = masses_g * 1e-3 * G
    k, offset = np.polyfit(force, raw, 1)
    if k == 0:
        raise ValueError("the readings do not change with the mass: is the load cell connected?")
    residual_counts = raw - (offset + k * force)
    residual_n = float(np.sqrt(np.mean((residual_counts / k) ** 2)))
    return LoadCellCalibration(float(offset), float(k), residual_n, sign)


class LoadCellReader:
    """Reads the Arduino's stream in a background thread.

    ``latest()`` gives (host time [s, time.monotonic], raw) of the newest sample;
    ``thrust()`` the newest force [N] (NaN before the first sample, and for a
    saturated reading). The newest ``keep`` samples are also kept in ``samples`` for
    tare and calibration (bounded, so a long run's memory stays flat); ``total`` counts
    every sample. ``skipped`` counts rejected lines; ``counts`` says why (``checksum``,
    ``garbled``, ``range``; ``startup`` before the first banner or reading), and counts ``lost`` lines (gaps in the sequence numbers),
    ``old_format`` lines (``old_after_protocol_2`` once protocol 2 was seen: bad lines, and
    ``downgrades``, ``downgraded`` as in the module docstring), ``saturated`` readings and ``jump_rejected`` readings (with
    ``max_jump_counts`` set: a reading further than that from the last good one is
    rejected unless the next confirms the new level). ``protocol`` is 2, or 1 once an
    old-format line was read (``warn`` is called once with the warning). The port is
    locked (``portlock``) while open: a second process is refused, naming the holder.
    ``error`` is set (and ``error_at``, host time) if the port fails: a disconnect.
    """

    def __init__(self, port, baud=57600, calibration=None, open_timeout_s=3.0, keep=2000,
                 max_jump_counts=0.0, warn=None, downgrade_lines=DOWNGRADE_LINES):
        if not (isinstance(downgrade_lines, int) and downgrade_lines >= 1):
            raise ValueError(f"downgrade_lines {downgrade_lines!r}: allowed a whole number ≥ 1")
        self.port_name = port
        self.baud = baud
        self.calibration = calibration
        self.open_timeout_s = open_timeout_s
        self.samples = collections.deque(maxlen=keep)  # (host time, raw)
        self.total = 0
        self.keep = keep
        self.skipped = 0
        self.banners = 0
        self.counts = collections.Counter()
        self.protocol = 2
        self.protocol_2_seen = False  # a protocol-2 line or banner arrived: old lines are bad from now on
        self.downgrade_lines = downgrade_lines
        self.downgraded = False  # downgrade_lines old lines in a row after protocol 2, no good line since
        self.downgrades = 0
        self._old_in_a_row = 0
        self.max_jump_counts = float(max_jump_counts or 0.0)
        self.warn = warn or (lambda message: None)
        self._last_seq = None
        self._started = False
        self._last_good = None
        self._candidate = None
        self._serial = None
        self._thread = None
        self._running = False
        self._lock = threading.Lock()
        self.error = None
        self.error_at = None
        from fishdrake.hardware.portlock import PortLock
        self.port_lock = PortLock(port, "load-cell port")

    def open(self):
        """Takes the port's lock, opens the serial port exclusively and starts the reader thread.
        Raises ``ValueError`` naming the port when it does not open. Returns self."""
        self.port_lock.acquire()
        try:
            self._serial = serial.Serial(self.port_name, self.baud, timeout=0.05)
        except (serial.SerialException, OSError) as error:
            self.port_lock.release()
            raise ValueError(f"cannot open load-cell port {self.port_name!r}: {error}") from None
        self.port_lock.exclusive()  # TIOCEXCL: no other program can open the port from now on
        self._running = True
        self._thread = threading.Thread(target=self._run, name="load-cell-reader", daemon=True)
        self._thread.start()
        return self

    def _run(self):
        first = True
        buffer = b""
        while self._running:
            try:
                # read what is there (at least 1 byte), so each line is stamped on arrival
                chunk = self._serial.read(max(1, self._serial.in_waiting))
            except (serial.SerialException, OSError, TypeError) as error:
                self.error_at = time.monotonic()
                self.error = error
                return
            if not chunk:
                continue
            buffer += chunk
            *lines, buffer = buffer.split(b"\n")
            now = time.monotonic()
            for line in lines:
                if first:
                    first = False  # the first line after opening may be cut: never trusted
                    if parse_line(line) is not None:
                        self.skipped += 1
                        continue
                self._take(line, now)

    def _take(self, line, now):
        """One received line: counted, checked and (if it is a reading) kept."""
        kind, raw, seq = parse_sample(line)
        if kind == "banner":
            if "protocol=2" in (line if isinstance(line, str) else bytes(line).decode("ascii", "replace")):
                self.protocol_2_seen = True
            self.banners += 1
            self._started = True
            self._last_seq = None  # the sketch restarts its count
            return
        if kind not in ("ok", "old"):
            if line.strip():
                self.skipped += 1
                # before the first banner or reading: the Uno's boot noise, not a fault
                self.counts[kind if self._started else "startup"] += 1
            return
        self._started = True
        if kind == "ok":
            self.protocol_2_seen = True
            self._old_in_a_row = 0
            self.downgraded = False
        elif self.protocol_2_seen:  # an old-format line after protocol 2: never a reading
            self.skipped += 1
            self.counts["old_after_protocol_2"] += 1
            self._old_in_a_row += 1
            if self._old_in_a_row >= self.downgrade_lines and not self.downgraded:
                self.downgraded = True
                self.downgrades += 1
                self.warn(f"load cell on {self.port_name} fell back to the old line format HX711,<raw> after "
                          f"protocol-2 lines ({self._old_in_a_row} in a row): those lines are not read")
            return
        if kind == "old":
            if self.protocol != 1:
                self.protocol = 1
                self.warn(f"load cell on {self.port_name} sends the old line format HX711,<raw> (no sequence "
                          f"number or checksum: lost bytes cannot be told from a reading); flash "
                          f"hw/hx711_loadcell/hx711_loadcell.ino")
            self.counts["old_format"] += 1
        elif self._last_seq is not None:
            self.counts["lost"] += (seq - self._last_seq - 1) % SEQ_MODULO
        if seq is not None:
            self._last_seq = seq
        saturated = raw in SATURATED
        if saturated:
            self.counts["saturated"] += 1
        elif self.max_jump_counts and self._last_good is not None \
                and abs(raw - self._last_good) > self.max_jump_counts:
            if self._candidate is None or abs(raw - self._candidate) > self.max_jump_counts:
                self._candidate = raw  # a spike, or the first reading of a new level
                self.counts["jump_rejected"] += 1
                return
        if not saturated:
            self._last_good, self._candidate = raw, None
        with self._lock:
            self.samples.append((now, raw))
            self.total += 1

    def close(self):
        """Stops the reader thread, closes the serial port and releases the port lock."""
        self._running = False
        if self._thread is not None:
            self._thread.join(timeout=1.0)
        if self._serial is not None:
            try:
                self._serial.close()
            except Exception:
                pass
        self.port_lock.release()

    def __enter__(self):
        return self.open()

    def __exit__(self, *exc):
        self.close()

    def latest(self):
        """The latest (host time [s], raw counts) sample, or (NaN, None) before the first."""
        with self._lock:
            return self.samples[-1] if self.samples else (math.nan, None)

    def thrust(self):
        """The latest reading as thrust [N]; NaN without a reading, a calibration, or on a saturated
        conversion."""
        _, raw = self.latest()
        if raw is None or self.calibration is None or raw in SATURATED:
            return math.nan
        return float(self.calibration.newtons(raw))

    def wait_for_samples(self, count, timeout_s=5.0):
        """Blocks until ``count`` new samples have arrived; returns their raw values."""
        if count > self.keep:
            raise ValueError(f"cannot wait for {count} samples: the reader keeps {self.keep}")
        with self._lock:
            start = self.total
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            with self._lock:
                new = self.total - start
                if new >= count:
                    recent = list(self.samples)[max(0, len(self.samples) - new):]
                    return [raw for _, raw in recent[:count]]
            if self.error is not None:
                raise ValueError(f"load-cell port {self.port_name} failed: {self.error}")
            time.sleep(0.01)
        raise ValueError(f"load cell on {self.port_name}: fewer than {count} samples in {timeout_s} s")

    def mean_raw(self, count=10, timeout_s=5.0):
        """Mean of the next ``count`` raw samples (≥ 10 for the tiny thesis masses)."""
        return float(np.mean(self.wait_for_samples(count, timeout_s)))

    def tare(self, count=10, timeout_s=5.0):
        """Sets the zero-load offset from the mean of the next samples; returns it."""
        offset = self.mean_raw(count, timeout_s)
        if self.calibration is not None:
            c = self.calibration
            self.calibration = LoadCellCalibration(offset, c.counts_per_newton, c.residual_n, c.sign)
        return offset


class LoadCellFault(RuntimeError):
    """The load cell stalled or disconnected (with ``stall_action`` "stop"). ``kind`` is
    the row flag: ``cell_stall`` or ``cell_disconnected``."""

    def __init__(self, message, kind):
        super().__init__(message)
        self.kind = kind


# Row flags a LoadCellMonitor can raise, and what each means (docs/hardware.md#load-cell-stream).
CELL_FLAGS = {
    "cell_stall": "no new reading for longer than stall_s",
    "cell_disconnected": "the load-cell port failed (unplugged)",
    "cell_saturated": "the newest reading is an HX711 saturation code (thrust logged as NaN)",
    "cell_jump": "a reading was rejected as an implausible jump since the previous row",
    "cell_bad_line": "a line failed its checksum or did not parse (or was old-format after protocol 2) since the "
                     "previous row",
    "cell_downgrade": "the stream fell back to the old, unchecked line format after protocol-2 lines",
    "cell_lost": "sequence numbers show lines lost since the previous row",
}


BAD_LINE_COUNTS = ("checksum", "garbled", "range", "old_after_protocol_2")  # reader counts behind cell_bad_line
HOST_CATCH_UP_S = 0.3  # after the host itself was held up, the stream gets this long to catch up


class LoadCellMonitor:
    """The load cell's health, once per control cycle (``sample``): the newest thrust,
    the reading's age and the row flags of ``CELL_FLAGS``. A stall (age > ``stall_s``)
    or a disconnect raises ``LoadCellFault`` if ``stall_action`` is "stop"; with
    "flag" the rows are marked and counted. ``report()`` is the summary's record.

    A stall is judged only while the host runs: when the checks themselves were held
    up (more than ``stall_s``/4 between two), the readings that queued meanwhile are
    still to be read, so for ``HOST_CATCH_UP_S`` no stall is declared (the age is
    still logged; ``host_gaps`` counts such gaps)."""

    def __init__(self, reader, stall_s=1.0, stall_action="stop"):
        if stall_action not in ("stop", "flag"):
            raise ValueError(f"stall_action {stall_action!r}: allowed 'stop' or 'flag'")
        self.reader = reader
        self.stall_s = stall_s
        self.stall_action = stall_action
        self.host_gaps = 0
        self._last_check = None
        self._grace_until = -math.inf
        self.rows = 0
        self.flag_rows = collections.Counter()
        self.stall_events = 0
        self.max_age_s = 0.0
        self.disconnected = False
        self._stalled = False
        self._first_check = None
        # Lines rejected before the monitor starts (the Uno's boot noise after the port
        # opened) are counted by the reader, not flagged on a row.
        self._seen = collections.Counter({
            "cell_jump": reader.counts["jump_rejected"], "cell_lost": reader.counts["lost"],
            "cell_bad_line": sum(reader.counts[k] for k in BAD_LINE_COUNTS),
            "cell_saturated": reader.counts["saturated"]})
        self.downgrades_reported = 0
        self.pending_fault = None

    def sample(self, now):
        """(thrust [N], age [s], flags) for a row at host time ``now``."""
        reader = self.reader
        if self._first_check is None:
            self._first_check = now
        if (self.stall_s is not None and self._last_check is not None
                and now - self._last_check > self.stall_s / 4):
            self.host_gaps += 1
            self._grace_until = now + HOST_CATCH_UP_S
        self._last_check = now
        self.rows += 1
        flags = []
        at, raw = reader.latest()
        age = now - (at if raw is not None else self._first_check)
        self.max_age_s = max(self.max_age_s, age)
        counts = reader.counts
        # Each flag covers every line since the previous row, so a row flags what arrived
        # between two control updates even when the loop runs slower than the cell.
        for flag, keys in (("cell_jump", ("jump_rejected",)), ("cell_bad_line", BAD_LINE_COUNTS),
                           ("cell_lost", ("lost",)), ("cell_saturated", ("saturated",))):
            total = sum(counts[k] for k in keys)
            if total > self._seen[flag]:
                flags.append(flag)
            self._seen[flag] = total
        if raw in SATURATED and "cell_saturated" not in flags:
            flags.append("cell_saturated")
        fault = None
        if reader.downgraded:
            flags.append("cell_downgrade")
            if reader.downgrades > self.downgrades_reported:
                self.downgrades_reported = reader.downgrades
                fault = (f"load cell on {reader.port_name} fell back to the old line format (no sequence number "
                         f"or checksum) after protocol-2 lines: its lines are no longer readings", "cell_downgrade")
        if reader.error is not None:
            flags.append("cell_disconnected")
            if not self.disconnected:
                self.disconnected = True
                fault = (f"load cell on {reader.port_name} disconnected: {reader.error} (last reading "
                         f"{age:.2f} s before)", "cell_disconnected")
        elif self.stall_s is not None and age > self.stall_s and now >= self._grace_until:
            flags.append("cell_stall")
            if not self._stalled:
                self._stalled = True
                self.stall_events += 1
                fault = fault or (f"load cell on {reader.port_name} stalled: no reading for {age:.2f} s (stall_s "
                         f"{self.stall_s} s)", "cell_stall")
        elif self.stall_s is None or age <= self.stall_s:
            self._stalled = False
        for flag in flags:
            self.flag_rows[flag] += 1
        # A saturated reading since the last row: the row's thrust is not a measurement.
        thrust = math.nan if "cell_saturated" in flags else reader.thrust()
        if fault is not None and self.stall_action == "stop":
            self.pending_fault = LoadCellFault(*fault)
        else:
            self.pending_fault = None
        return thrust, age, flags

    def report(self):
        """The run's load-cell record for ``summary.json``: protocol, sample count, stalls,
        disconnection, rejected lines and readings, and the flagged rows by flag."""
        r = self.reader
        return {"protocol": r.protocol, "samples": r.total, "downgrades": r.downgrades, "max_age_s": self.max_age_s,
                "stall_s": self.stall_s, "stall_action": self.stall_action, "stall_events": self.stall_events,
                "host_gaps": self.host_gaps,
                "disconnected": self.disconnected,
                "error": None if r.error is None else f"{type(r.error).__name__}: {r.error}",
                "rows_flagged": dict(self.flag_rows),
                "lines": {"bad_checksum": r.counts["checksum"], "garbled": r.counts["garbled"],
                          "out_of_range": r.counts["range"], "lost": r.counts["lost"],
                          "old_format": r.counts["old_format"],
                          "old_format_after_protocol_2": r.counts["old_after_protocol_2"], "banners": r.banners,
                          "startup_noise": r.counts["startup"]},
                "readings": {"saturated": r.counts["saturated"], "jump_rejected": r.counts["jump_rejected"],
                             "max_jump_counts": r.max_jump_counts}}


class LoadCellEmulator:
    """An Arduino + HX711 on a pty: prints the banner, then one sample line at
    ``rate_hz`` (``protocol`` 2, the sketch's ``HX711,<seq>,<raw>,<CC>``, or 1, the old
    ``HX711,<raw>``) with raw = offset + counts_per_newton·F(t) + noise, F from
    ``force_source()`` [N]. Faults: ``inject_garbage()`` sends a junk line and a cut
    line; ``reset()`` re-sends the banner mid-stream (as the Uno does when re-opened);
    ``stall(seconds)`` sends nothing for that long; ``disconnect()`` closes the pty (an
    unplugged Arduino); ``join_next()`` loses the bytes between the next two lines, so
    they arrive as one (``HX711,1000`` + ``010``); ``saturate(count)`` sends the
    saturation code 8388607 for the next ``count`` samples; ``downgrade()`` switches the
    stream to the old line format from the next line on."""

    def __init__(self, force_source=lambda: 0.0, offset_counts=84000.0, counts_per_newton=2.2e5,
                 rate_hz=10.0, noise_counts=20.0, seed=0, protocol=2):
        self.force_source = force_source
        self.offset_counts = offset_counts
        self.counts_per_newton = counts_per_newton
        self.rate_hz = rate_hz
        self.noise_counts = noise_counts
        self._rng = np.random.default_rng(seed)
        self._pending = []
        self._lock = threading.Lock()
        self.protocol = protocol
        self._seq = 0
        self._stall_until = 0.0
        self._join = False
        self._saturate = 0
        self._disconnect = False
        self.sent = 0
        self.device_path = None
        self._master = self._slave = None
        self._running = False

    def start(self):
        """Opens the emulator's pseudo-terminal (``device_path``) and starts streaming. Returns
        self."""
        from fishdrake.hardware.emulator import open_raw_pty

        self._master, self._slave, self.device_path = open_raw_pty()
        self._running = True
        self._pending.append("\xff\x00boot" + "\r\n" + self._banner() + "\r\n")
        self._thread = threading.Thread(target=self._run, name="load-cell-emulator", daemon=True)
        self._thread.start()
        return self

    def raw_for(self, force_n):
        """The raw counts the emulated HX711 reports for ``force_n`` [N]."""
        return int(round(self.offset_counts + self.counts_per_newton * force_n))

    def inject_garbage(self):
        """Queues a burst of malformed lines (a fault the reader must reject and count)."""
        with self._lock:
            self._pending.append("HX7#1,12\r\nX711,-55\r\n\x00\x13 noise\r\n")

    def reset(self):
        """Emulates an Arduino reset: its banner again and the sequence number back to 0."""
        with self._lock:
            self._pending.append(self._banner() + "\r\n")
            self._seq = 0

    def _banner(self):
        return BANNER if self.protocol == 2 else "fishdrake-hx711 ready gain=128"

    def stall(self, seconds):
        """Nothing is sent for ``seconds`` from now (the conversions are lost)."""
        with self._lock:
            self._stall_until = time.monotonic() + seconds

    def disconnect(self):
        """The Arduino is unplugged: the pty master closes."""
        with self._lock:
            self._disconnect = True

    def join_next(self):
        """The next line loses its end and the following one its start: one joined line."""
        with self._lock:
            self._join = True

    def downgrade(self):
        """From the next line on, the old ``HX711,<raw>`` format (an old sketch's stream)."""
        with self._lock:
            self.protocol = 1

    def saturate(self, count=1):
        """Makes the next ``count`` conversions report the HX711's saturated value."""
        with self._lock:
            self._saturate += count

    def _line(self, raw):
        text = format_line(self._seq, raw) if self.protocol == 2 else f"HX711,{raw}"
        self._seq = (self._seq + 1) % SEQ_MODULO
        return text

    def _run(self):
        next_t = time.monotonic()
        held = None  # a line whose end was lost (join_next), waiting for the next one
        while self._running:
            next_t += 1.0 / self.rate_hz
            delay = next_t - time.monotonic()
            if delay > 0:
                time.sleep(delay)
            raw = self.raw_for(float(self.force_source())) + int(round(self._rng.normal(0, self.noise_counts)))
            raw = max(RAW_MIN, min(RAW_MAX, raw))
            with self._lock:
                if self._disconnect:
                    from fishdrake.hardware.emulator import close_pty
                    close_pty(self._master)
                    self._master = None
                    return
                if self._saturate:
                    self._saturate -= 1
                    raw = RAW_MAX
                if time.monotonic() < self._stall_until:
                    continue  # no conversion: the sequence number does not advance
                line = self._line(raw)
                if held is not None:  # the lost bytes: the held line's end and this one's start
                    line, held = held + line[len("HX711,") + 1:], None
                elif self._join:
                    self._join, held = False, line
                    continue
                text = "".join(self._pending) + line + "\r\n"
                self._pending.clear()
            try:
                os.write(self._master, text.encode("latin-1"))
                self.sent += 1
            except OSError:
                return

    def stop(self):
        """Stops streaming and closes the pseudo-terminal."""
        self._running = False
        if getattr(self, "_thread", None) is not None:
            self._thread.join(timeout=1.0)
        from fishdrake.hardware.emulator import close_pty

        close_pty(self._master, self._slave)

    def __enter__(self):
        return self.start()

    def __exit__(self, *exc):
        self.stop()
