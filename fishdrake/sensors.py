"""The rig's load-cell chain as the thesis's rig measured it: a post-processing model of
the logged reaction force (pure functions, SI units).

The thesis's load cell feeds an HX711 24-bit ADC read by an Arduino (§4, Fig. 4.x); the
HX711 converts at 10 samples/s (RATE pin low) or 80 samples/s (RATE high), and each
conversion is a sigma-delta average over its conversion period. So each reported sample
is modelled as the mean force over the 1/rate before it, then optionally low-passed (the
thesis documents no filter; ``lowpass_hz`` = 0 leaves it out) and quantized to the
calibration's counts per newton (0: no quantization). Table 5.1's max/min are
compared with this sensed signal; the raw reaction swings about ten times wider, because
the links' inertial reactions at twice the tail frequency are averaged away.
"""

from dataclasses import dataclass

import numpy as np

HX711_RATES_HZ = (10.0, 80.0)


@dataclass
class LoadCellSensor:
    """The load-cell model applied to a run's reaction force: the HX711's sample rate, conversion
    averaging, an optional low-pass and quantization (off by default: the thesis documents none)."""
    sample_rate_hz: float = 10.0  # HX711 output rate: 10 (RATE low, the thesis's) or 80 samples/s
    conversion_averaging: bool = True  # each sample is the mean force over its conversion period
    lowpass_hz: float = 0.0  # optional Butterworth low-pass on the samples [Hz]; 0 → none (thesis: none)
    lowpass_order: int = 2
    counts_per_newton: float = 0.0  # quantization step 1/counts_per_newton [N]; 0 → none

    def __post_init__(self):
        validate_sensor(self)


def validate_sensor(sensor, prefix="load_cell"):
    """Raises ``ValueError`` naming the bad field (under ``prefix``) and what is allowed: the sample
    rate must be an HX711 rate, the low-pass below the samples' Nyquist frequency."""
    if sensor.sample_rate_hz not in HX711_RATES_HZ:
        raise ValueError(f"{prefix}.sample_rate_hz = {sensor.sample_rate_hz!r} is not an HX711 rate; "
                         f"allowed: {', '.join(f'{r:g}' for r in HX711_RATES_HZ)}")
    if not (np.isfinite(sensor.lowpass_hz) and 0.0 <= sensor.lowpass_hz < sensor.sample_rate_hz / 2):
        raise ValueError(f"{prefix}.lowpass_hz = {sensor.lowpass_hz!r} must be 0 (off) or in (0, "
                         f"{sensor.sample_rate_hz / 2:g}) Hz, below the samples' Nyquist frequency")
    if int(sensor.lowpass_order) != sensor.lowpass_order or not 1 <= sensor.lowpass_order <= 8:
        raise ValueError(f"{prefix}.lowpass_order = {sensor.lowpass_order!r} must be an integer 1-8")
    if not (np.isfinite(sensor.counts_per_newton) and sensor.counts_per_newton >= 0):
        raise ValueError(f"{prefix}.counts_per_newton = {sensor.counts_per_newton!r} must be finite and >= 0")
    return sensor


def sense_load_cell(time_s, force_n, sensor):
    """(sample times [s], sensed force [N]) of the HX711 chain for a force signal sampled
    at ``time_s`` (finer than the sensor's rate). Samples fall at k/rate from the first
    whole conversion on; a signal shorter than one conversion gives none."""
    from scipy.signal import butter, lfilter, lfilter_zi

    t = np.asarray(time_s, dtype=float)
    f = np.asarray(force_n, dtype=float)
    period = 1.0 / sensor.sample_rate_hz
    first = np.ceil((t[0] + (period if sensor.conversion_averaging else 0.0)) / period - 1e-9)
    times = np.arange(first, np.floor(t[-1] / period + 1e-9) + 1) * period
    if times.size == 0:
        return times, np.zeros(0)
    if sensor.conversion_averaging:
        # ∫f dt by the trapezoid rule, read at the conversion boundaries: mean over each.
        integral = np.concatenate([[0.0], np.cumsum(0.5 * (f[1:] + f[:-1]) * np.diff(t))])
        values = (np.interp(times, t, integral) - np.interp(times - period, t, integral)) / period
    else:
        values = np.interp(times, t, f)
    if sensor.lowpass_hz > 0:
        b, a = butter(int(sensor.lowpass_order), sensor.lowpass_hz, fs=sensor.sample_rate_hz)
        values, _ = lfilter(b, a, values, zi=lfilter_zi(b, a) * values[0])
    if sensor.counts_per_newton > 0:
        values = np.round(values * sensor.counts_per_newton) / sensor.counts_per_newton
    return times, values


def describe(sensor):
    """The sensor model in words, for a run's summary."""
    parts = [f"HX711 at {sensor.sample_rate_hz:g} samples/s"]
    parts.append("conversion-averaged" if sensor.conversion_averaging else "point samples")
    parts.append(f"{sensor.lowpass_order}-order low-pass at {sensor.lowpass_hz:g} Hz" if sensor.lowpass_hz
                 else "no low-pass")
    return ", ".join(parts)
