"""The thrust load cell: an HX711 read by an Arduino Uno that streams over USB serial.

Line protocol of ``hw/hx711_loadcell/hx711_loadcell.ino`` (one line per conversion,
10 SPS with the RATE pin low; docs/hardware.md#load-cell-stream)::

    fishdrake-hx711 ready gain=128      (banner, after each reset)
    HX711,<raw>                         (raw 24-bit two's-complement reading, decimal)

The prefix makes a partial line (the Uno resets on port open; a USB hiccup drops bytes)
fail to parse instead of yielding a wrong number. ``LoadCellReader`` timestamps each
sample on the host when its line arrives (the HX711's internal oscillator is not exactly
10 Hz), skips the banner and any garbage, and converts counts to newtons with a
``LoadCellCalibration``:

    F = sign · (raw − offset) / counts_per_newton          [N]

``calibrate`` fits raw = offset + k·m·g by least squares over known masses (the thesis
used 6.5 g and 4 g, plus the empty pan) and reports the RMS residual in newtons.
``LoadCellEmulator`` streams such lines on a pty for dry runs and tests.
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
LINE = re.compile(r"^HX711,(-?\d{1,8})$")
RAW_MIN, RAW_MAX = -0x800000, 0x7FFFFF
BANNER = "fishdrake-hx711 ready gain=128"


def parse_line(line):
    """The raw count of a sample line, or None for a banner, partial or garbage line."""
    if isinstance(line, (bytes, bytearray)):
        line = line.decode("ascii", errors="replace")
    match = LINE.match(line.strip())
    if not match:
        return None
    value = int(match.group(1))
    return value if RAW_MIN <= value <= RAW_MAX else None


@dataclass(frozen=True)
class LoadCellCalibration:
    offset_counts: float  # raw reading at zero load [counts]
    counts_per_newton: float  # [counts/N]
    residual_n: float = math.nan  # RMS fit residual [N]
    sign: float = 1.0

    def newtons(self, raw):
        if not self.counts_per_newton:
            raise ValueError("the load cell is not calibrated (counts_per_newton = 0); run calibrate()")
        return self.sign * (np.asarray(raw, dtype=float) - self.offset_counts) / self.counts_per_newton

    @classmethod
    def from_config(cls, config):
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
    ``thrust()`` the newest force [N] (NaN before the first sample). The newest ``keep``
    samples are also kept in ``samples`` for tare and calibration (bounded, so a long
    run's memory stays flat); ``total`` counts every sample. ``skipped`` counts
    rejected lines.
    """

    def __init__(self, port, baud=57600, calibration=None, open_timeout_s=3.0, keep=2000):
        self.port_name = port
        self.baud = baud
        self.calibration = calibration
        self.open_timeout_s = open_timeout_s
        self.samples = collections.deque(maxlen=keep)  # (host time, raw)
        self.total = 0
        self.keep = keep
        self.skipped = 0
        self.banners = 0
        self._serial = None
        self._thread = None
        self._running = False
        self._lock = threading.Lock()
        self.error = None

    def open(self):
        try:
            self._serial = serial.Serial(self.port_name, self.baud, timeout=0.05)
        except (serial.SerialException, OSError) as error:
            raise ValueError(f"cannot open load-cell port {self.port_name!r}: {error}") from None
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
                text = line.decode("ascii", errors="replace").strip()
                if text.startswith("fishdrake-hx711"):
                    self.banners += 1
                    continue
                raw = parse_line(text)
                if raw is None:
                    if text:
                        self.skipped += 1
                    continue
                with self._lock:
                    self.samples.append((now, raw))
                    self.total += 1

    def close(self):
        self._running = False
        if self._thread is not None:
            self._thread.join(timeout=1.0)
        if self._serial is not None:
            try:
                self._serial.close()
            except Exception:
                pass

    def __enter__(self):
        return self.open()

    def __exit__(self, *exc):
        self.close()

    def latest(self):
        with self._lock:
            return self.samples[-1] if self.samples else (math.nan, None)

    def thrust(self):
        _, raw = self.latest()
        if raw is None or self.calibration is None:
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


class LoadCellEmulator:
    """An Arduino + HX711 on a pty: prints the banner, then ``HX711,<raw>`` at
    ``rate_hz`` with raw = offset + counts_per_newton·F(t) + noise, F from
    ``force_source()`` [N]. Faults: ``inject_garbage()`` sends a junk line and a cut
    line; ``reset()`` re-sends the banner mid-stream (as the Uno does when re-opened)."""

    def __init__(self, force_source=lambda: 0.0, offset_counts=84000.0, counts_per_newton=2.2e5,
                 rate_hz=10.0, noise_counts=20.0, seed=0):
        self.force_source = force_source
        self.offset_counts = offset_counts
        self.counts_per_newton = counts_per_newton
        self.rate_hz = rate_hz
        self.noise_counts = noise_counts
        self._rng = np.random.default_rng(seed)
        self._pending = []
        self._lock = threading.Lock()
        self.sent = 0
        self.device_path = None
        self._master = self._slave = None
        self._running = False

    def start(self):
        from fishdrake.hardware.emulator import open_raw_pty

        self._master, self._slave, self.device_path = open_raw_pty()
        self._running = True
        self._pending.append("\xff\x00boot" + "\r\n" + BANNER + "\r\n")
        self._thread = threading.Thread(target=self._run, name="load-cell-emulator", daemon=True)
        self._thread.start()
        return self

    def raw_for(self, force_n):
        return int(round(self.offset_counts + self.counts_per_newton * force_n))

    def inject_garbage(self):
        with self._lock:
            self._pending.append("HX7#1,12\r\nX711,-55\r\n\x00\x13 noise\r\n")

    def reset(self):
        with self._lock:
            self._pending.append(BANNER + "\r\n")

    def _run(self):
        next_t = time.monotonic()
        while self._running:
            next_t += 1.0 / self.rate_hz
            delay = next_t - time.monotonic()
            if delay > 0:
                time.sleep(delay)
            raw = self.raw_for(float(self.force_source())) + int(round(self._rng.normal(0, self.noise_counts)))
            raw = max(RAW_MIN, min(RAW_MAX, raw))
            with self._lock:
                text = "".join(self._pending) + f"HX711,{raw}\r\n"
                self._pending.clear()
            try:
                os.write(self._master, text.encode("latin-1"))
                self.sent += 1
            except OSError:
                return

    def stop(self):
        self._running = False
        if getattr(self, "_thread", None) is not None:
            self._thread.join(timeout=1.0)
        from fishdrake.hardware.emulator import close_pty

        close_pty(self._master, self._slave)

    def __enter__(self):
        return self.start()

    def __exit__(self, *exc):
        self.stop()
