"""Fish body waves h(x, t) and joint-space drives (thesis §2.1.3, §3.1.1, eq. 1–6).

Every wave is a lateral displacement h [m] of the backbone at streamwise position
x [m] (head at x = 0) and time t [s], with analytic ∂h/∂t and ∂h/∂x. All methods
broadcast over x and t with numpy rules, so ``wave.h(x[None, :], t[:, None])`` gives
a (len(t), len(x)) table.

Conventions shared with the discretization (``fishdrake.kinematics``):
  * x grows from head to tail; the robot's tail starts at ``tail_start_m`` (the middle
    of the body for the thesis's carangiform design, §3.1.2) and ends at the body's end.
  * ``domain_end_m`` is the last x at which the wave is defined (the body's end).
"""

from dataclasses import dataclass

import numpy as np


def _check_positive(name, value):
    if not np.isfinite(value) or value <= 0:
        raise ValueError(f"{name} must be a finite number > 0, got {value!r}")


class BodyWave:
    """Base class: subclasses implement h, dh_dt, dh_dx."""

    #: temporal frequency of the wave [Hz]
    frequency_hz: float
    # tail_start_m: streamwise x [m] where the robotic tail starts (the fixed rig base);
    # domain_end_m: the last streamwise x [m] on which the wave is defined.

    @property
    def period_s(self):
        return 1.0 / self.frequency_hz

    # Waves defined on the robot's body (``body_length_m``, ``tail_start_fraction``): the
    # tail runs from the start fraction of the body to its end. BcfWave sets both directly.
    @property
    def tail_start_m(self):
        return self.tail_start_fraction * self.body_length_m

    @property
    def domain_end_m(self):
        return self.body_length_m

    def _check_tail_start_fraction(self):
        if not 0.0 <= self.tail_start_fraction < 1.0:
            raise ValueError(
                f"tail_start_fraction must be in [0, 1), got {self.tail_start_fraction!r}")

    @property
    def tail_length_m(self):
        return self.domain_end_m - self.tail_start_m

    def h(self, x, t):
        """The lateral displacement h(x, t) [m] at body position ``x`` [m] (from the head) and time
        ``t`` [s]; broadcasts."""
        raise NotImplementedError

    def dh_dt(self, x, t):
        """∂h/∂t [m/s] at body position ``x`` [m] (from the head) and time ``t`` [s], analytic."""
        raise NotImplementedError

    def dh_dx(self, x, t):
        """∂h/∂x (the body's slope) at ``x`` [m] and ``t`` [s], analytic."""
        raise NotImplementedError

    def describe(self):
        """A one-line description of the wave with its equation and parameters."""
        return repr(self)


@dataclass(frozen=True)
class CarangiformWave(BodyWave):
    """Carangiform wave, thesis eq. (4):

        h(x, t) = l·(c0 + c1·ξ + c2·ξ²)·cos(2π k ξ − 2π f t),   ξ = x/l ∈ [0, 1]

    The thesis gives c0, c1, c2 in body lengths (so the envelope is scaled by l here:
    the tip amplitude is 0.1 l) and does not give the wave number k. Default k = 1
    (one wavelength per body length), the value used with these coefficients in the
    carangiform kinematics literature the thesis cites (λ ≈ 0.95–1.0 l).
    """

    body_length_m: float = 0.50508  # l: twice the built tail (Table 4.1), tail on the posterior half
    frequency_hz: float = 0.75  # f: the trevally's drive frequency (Table 5.1)
    wave_number: float = 1.0  # k: wavelengths per body length (thesis silent)
    c0: float = 0.02  # envelope coefficients in body lengths [43]
    c1: float = -0.0825
    c2: float = 0.1625
    tail_start_fraction: float = 0.5  # the tail starts at mid-body (§3.1.2)

    def __post_init__(self):
        _check_positive("body_length_m", self.body_length_m)
        _check_positive("frequency_hz", self.frequency_hz)
        if not np.isfinite(self.wave_number):
            raise ValueError(f"wave_number must be finite, got {self.wave_number!r}")
        self._check_tail_start_fraction()

    def envelope(self, x):
        """The amplitude envelope l(c0 + c1 x/l + c2 (x/l)²) [m] of eq. (4)."""
        xi = np.asarray(x, dtype=float) / self.body_length_m
        return self.body_length_m * (self.c0 + self.c1 * xi + self.c2 * xi**2)

    def _phase(self, x, t):
        xi = np.asarray(x, dtype=float) / self.body_length_m
        return 2 * np.pi * self.wave_number * xi - 2 * np.pi * self.frequency_hz * np.asarray(t, dtype=float)

    def h(self, x, t):
        return self.envelope(x) * np.cos(self._phase(x, t))

    def dh_dt(self, x, t):
        return self.envelope(x) * 2 * np.pi * self.frequency_hz * np.sin(self._phase(x, t))

    def dh_dx(self, x, t):
        xi = np.asarray(x, dtype=float) / self.body_length_m
        d_envelope = self.c1 + 2 * self.c2 * xi  # d(l·poly(ξ))/dx = poly'(ξ)
        k_x = 2 * np.pi * self.wave_number / self.body_length_m
        phase = self._phase(x, t)
        return d_envelope * np.cos(phase) - self.envelope(x) * k_x * np.sin(phase)

    def describe(self):
        return (f"carangiform, eq. (4): h = l(c0 + c1 x/l + c2 (x/l)^2) cos(2π k x/l − 2π f t), "
                f"l = {self.body_length_m*1e3:.1f} mm, c = ({self.c0}, {self.c1}, {self.c2}), "
                f"k = {self.wave_number}, f = {self.frequency_hz} Hz")


@dataclass(frozen=True)
class AnguilliformWave(BodyWave):
    """Anguilliform (butterfish) wave, thesis eq. (5), mapped onto the robot.

    The thesis's wave is biological: h_b(x_b, t_b) = a·e^{b x_b}·sin(2π(x_b − C t_b)/λ),
    a = 1.7 mm, b = 21.5 1/m, λ = 0.096 m, C = 0.192 m/s (so f_b = C/λ = 2 Hz), on a fish
    of (unstated) length l_b. The robot runs it on a body of length l at its drive
    frequency f. The mapping used here is geometric and temporal similarity:

        x_b = x·(l_b/l),   t_b = t·(f/f_b),   h(x, t) = (l/l_b)·h_b(x_b, t_b)

    so the wave keeps its shape in body lengths (wavelength λ/l_b bodies, envelope growth
    e^{b l_b ξ}) and its period becomes the drive's. The thesis does not give l_b;
    the default 0.10 m makes the envelope grow 8.6× along the body to a tip amplitude of
    0.146 l (the largest of the three species, as their Table 5.1 amplitudes are) with
    about one wavelength per body. It is a parameter: set ``biological_length_m``.
    """

    body_length_m: float = 0.50508  # l: robot body length (the butterfish is taken 50 cm, §3.1.1.2)
    frequency_hz: float = 0.5  # f: the robot's drive frequency (Table 5.1)
    head_amplitude_m: float = 1.7e-3  # a
    amplitude_rise_per_m: float = 21.5  # b
    wavelength_m: float = 0.096  # λ
    wave_speed_m_s: float = 0.192  # C
    biological_length_m: float = 0.10  # l_b: length of the fish the model describes (thesis silent)
    tail_start_fraction: float = 0.5

    def __post_init__(self):
        for name in ("body_length_m", "frequency_hz", "head_amplitude_m", "wavelength_m",
                     "wave_speed_m_s", "biological_length_m"):
            _check_positive(name, getattr(self, name))
        if not np.isfinite(self.amplitude_rise_per_m):
            raise ValueError(f"amplitude_rise_per_m must be finite, got {self.amplitude_rise_per_m!r}")
        self._check_tail_start_fraction()

    @property
    def biological_frequency_hz(self):
        return self.wave_speed_m_s / self.wavelength_m

    @property
    def _space_scale(self):  # x_b per x
        return self.biological_length_m / self.body_length_m

    @property
    def _time_scale(self):  # t_b per t
        return self.frequency_hz / self.biological_frequency_hz

    def _bio(self, x, t):
        xb = np.asarray(x, dtype=float) * self._space_scale
        tb = np.asarray(t, dtype=float) * self._time_scale
        envelope = self.head_amplitude_m * np.exp(self.amplitude_rise_per_m * xb)
        phase = 2 * np.pi / self.wavelength_m * (xb - self.wave_speed_m_s * tb)
        return envelope, phase

    def envelope(self, x):
        """The amplitude envelope of eq. (5) mapped onto the robot's body [m]."""
        return self._bio(x, 0.0)[0] / self._space_scale

    def h(self, x, t):
        envelope, phase = self._bio(x, t)
        return envelope * np.sin(phase) / self._space_scale

    def dh_dt(self, x, t):
        envelope, phase = self._bio(x, t)
        dphase_dt = -2 * np.pi / self.wavelength_m * self.wave_speed_m_s * self._time_scale
        return envelope * np.cos(phase) * dphase_dt / self._space_scale

    def dh_dx(self, x, t):
        envelope, phase = self._bio(x, t)
        k = 2 * np.pi / self.wavelength_m
        # d/dx of (1/s)·a e^{b s x} sin(k(s x − C t_b)) = a e^{bsx}(b sin + k cos)
        return envelope * (self.amplitude_rise_per_m * np.sin(phase) + k * np.cos(phase))

    def describe(self):
        return (f"anguilliform, eq. (5): h_b = a e^(b x) sin(2π(x − C t)/λ), a = {self.head_amplitude_m*1e3} mm, "
                f"b = {self.amplitude_rise_per_m} 1/m, λ = {self.wavelength_m} m, C = {self.wave_speed_m_s} m/s "
                f"({self.biological_frequency_hz:.2f} Hz), mapped from a {self.biological_length_m*1e3:.0f} mm fish "
                f"onto l = {self.body_length_m*1e3:.1f} mm at f = {self.frequency_hz} Hz")


@dataclass(frozen=True)
class OstraciiformWave(BodyWave):
    """Ostraciiform (boxfish) motion, thesis eq. (6): only the caudal peduncle moves,

        θ(t) = A·sin(2π f t + φ),

    a rigid body up to the peduncle at x_p and a straight caudal segment rotating about it:
    h(x, t) = 0 for x ≤ x_p and (x − x_p)·tan θ(t) beyond. Its 'wave' is what the last
    link traces, so discretizing it with a joint at x_p gives θ_caudal = θ(t) and zero
    elsewhere. Defaults: Table 5.1's boxfish drive, peduncle at the built tail's third
    joint (mid-body + 107.52 + 77.56 mm).
    """

    peduncle_m: float = 0.25254 + 0.10752 + 0.07756  # x_p [m]
    amplitude_rad: float = np.deg2rad(20.0)  # A
    frequency_hz: float = 0.55  # f
    phase_rad: float = 0.0  # φ
    body_length_m: float = 0.50508
    tail_start_fraction: float = 0.5

    def __post_init__(self):
        _check_positive("frequency_hz", self.frequency_hz)
        _check_positive("body_length_m", self.body_length_m)
        if not (self.tail_start_m <= self.peduncle_m < self.body_length_m):
            raise ValueError(
                f"peduncle_m = {self.peduncle_m!r} must lie on the tail, in "
                f"[{self.tail_start_m}, {self.body_length_m}) m")
        if not (np.isfinite(self.amplitude_rad) and abs(self.amplitude_rad) < np.pi / 2):
            raise ValueError(f"amplitude_rad must be finite with |A| < π/2, got {self.amplitude_rad!r}")

    def theta(self, t):
        """The caudal joint's angle θ(t) = A sin(2π f t + φ) [rad] (eq. 6)."""
        return self.amplitude_rad * np.sin(2 * np.pi * self.frequency_hz * np.asarray(t, dtype=float) + self.phase_rad)

    def theta_dot(self, t):
        """The caudal joint's angular velocity dθ/dt [rad/s]."""
        w = 2 * np.pi * self.frequency_hz
        return self.amplitude_rad * w * np.cos(w * np.asarray(t, dtype=float) + self.phase_rad)

    def h(self, x, t):
        return np.maximum(np.asarray(x, dtype=float) - self.peduncle_m, 0.0) * np.tan(self.theta(t))

    def dh_dt(self, x, t):
        arm = np.maximum(np.asarray(x, dtype=float) - self.peduncle_m, 0.0)
        return arm * self.theta_dot(t) / np.cos(self.theta(t)) ** 2

    def dh_dx(self, x, t):
        beyond = (np.asarray(x, dtype=float) > self.peduncle_m).astype(float)
        return beyond * np.tan(self.theta(t))

    def describe(self):
        return (f"ostraciiform, eq. (6): θ = A sin(2π f t + φ) at the caudal peduncle x = "
                f"{self.peduncle_m*1e3:.1f} mm, A = {np.rad2deg(self.amplitude_rad):.1f}°, "
                f"f = {self.frequency_hz} Hz, φ = {np.rad2deg(self.phase_rad):.1f}°")


@dataclass(frozen=True)
class BcfWave(BodyWave):
    """The BCF body-wave function, thesis eq. (1):

        y(x, t) = (C1·x + C2·x²)·sin(k x + s·ω t),   s = ±1

    with x measured from the tail's start (the head of the propulsive part). Eq. (2)
    is this wave sampled at M instants of one period, t_i = i·T/M (``sample_times``);
    the sign s is the initial direction of the tail (s = −1: a wave travelling to the tail).
    """

    c1: float = 0.05  # [1]
    c2: float = 0.09  # [1/m]
    wave_number_per_m: float = 2 * np.pi / 0.5  # k [rad/m]
    frequency_hz: float = 0.75  # ω = 2π f
    direction: int = -1  # s
    tail_start_m: float = 0.0
    domain_end_m: float = 0.25254

    def __post_init__(self):
        _check_positive("frequency_hz", self.frequency_hz)
        if self.direction not in (-1, 1):
            raise ValueError(f"direction must be +1 or −1, got {self.direction!r}")
        if not self.domain_end_m > self.tail_start_m:
            raise ValueError(
                f"domain_end_m = {self.domain_end_m!r} must exceed tail_start_m = {self.tail_start_m!r}")

    def sample_times(self, count):
        """The instants t_i = i·T/M, i = 0…M−1, of eq. (2)."""
        return np.arange(count) * self.period_s / count

    def _arg(self, x, t):
        xr = np.asarray(x, dtype=float) - self.tail_start_m
        return xr, self.wave_number_per_m * xr + self.direction * 2 * np.pi * self.frequency_hz * np.asarray(t, dtype=float)

    def h(self, x, t):
        xr, arg = self._arg(x, t)
        return (self.c1 * xr + self.c2 * xr**2) * np.sin(arg)

    def dh_dt(self, x, t):
        xr, arg = self._arg(x, t)
        return (self.c1 * xr + self.c2 * xr**2) * np.cos(arg) * self.direction * 2 * np.pi * self.frequency_hz

    def dh_dx(self, x, t):
        xr, arg = self._arg(x, t)
        return ((self.c1 + 2 * self.c2 * xr) * np.sin(arg)
                + (self.c1 * xr + self.c2 * xr**2) * np.cos(arg) * self.wave_number_per_m)


@dataclass(frozen=True)
class HarmonicDrive:
    """Joint-space drive, thesis eq. (3): θ_i(t) = θ̄_i + A_i·sin(2π f_i t + φ_i).

    Angles are relative (servo) angles in radians. ``frequency_hz`` may be one number
    (all joints) or one per joint. ``positions(t)`` and ``velocities(t)`` take a scalar
    or a 1-D array of times and return shape (N,) or (len(t), N).
    """

    amplitudes_rad: tuple
    phases_rad: tuple
    frequency_hz: object  # float or tuple of floats
    offsets_rad: tuple = None

    def __post_init__(self):
        amplitudes = np.asarray(self.amplitudes_rad, dtype=float).ravel()
        n = amplitudes.size
        if n < 1:
            raise ValueError("a HarmonicDrive needs at least one joint")
        phases = np.asarray(self.phases_rad, dtype=float).ravel()
        offsets = np.zeros(n) if self.offsets_rad is None else np.asarray(self.offsets_rad, dtype=float).ravel()
        freqs = np.broadcast_to(np.asarray(self.frequency_hz, dtype=float), (n,)).copy() \
            if np.size(self.frequency_hz) in (1, n) else None
        if phases.size != n or offsets.size != n or freqs is None:
            raise ValueError(
                f"amplitudes ({n}), phases ({phases.size}), offsets ({offsets.size}) and "
                f"frequencies ({np.size(self.frequency_hz)}) must have one value per joint")
        for name, arr in (("amplitudes_rad", amplitudes), ("phases_rad", phases),
                          ("offsets_rad", offsets), ("frequency_hz", freqs)):
            bad = np.flatnonzero(~np.isfinite(arr))
            if bad.size:
                raise ValueError(f"{name}[{bad[0]}] = {float(arr[bad[0]])!r} is not finite")
        bad = np.flatnonzero(freqs <= 0)
        if bad.size:
            raise ValueError(f"frequency_hz of joint {bad[0] + 1} is {float(freqs[bad[0]])!r}; it must be > 0 Hz")
        object.__setattr__(self, "amplitudes_rad", amplitudes)
        object.__setattr__(self, "phases_rad", phases)
        object.__setattr__(self, "offsets_rad", offsets)
        object.__setattr__(self, "frequency_hz", freqs)

    @classmethod
    def from_degrees(cls, amplitudes_deg, phases_deg, frequency_hz, offsets_deg=None):
        """A drive from amplitudes, phases and offsets in degrees (Table 5.1's units) and the
        frequency [Hz]."""
        return cls(np.deg2rad(amplitudes_deg), np.deg2rad(phases_deg), frequency_hz,
                   None if offsets_deg is None else np.deg2rad(offsets_deg))

    @property
    def num_joints(self):
        return self.amplitudes_rad.size

    @property
    def period_s(self):
        """The period of the slowest joint (the drive's period when all share f)."""
        return 1.0 / np.min(self.frequency_hz)

    def _arg(self, t):
        t = np.asarray(t, dtype=float)
        return 2 * np.pi * self.frequency_hz * t[..., None] + self.phases_rad

    def positions(self, t):
        """Joint angles θ_i(t) = θ̄_i + A_i sin(2π f t + φ_i) [rad] at times ``t`` [s] (eq. 3)."""
        return self.offsets_rad + self.amplitudes_rad * np.sin(self._arg(t))

    def velocities(self, t):
        """Joint angular velocities [rad/s] at times ``t`` [s]."""
        return self.amplitudes_rad * 2 * np.pi * self.frequency_hz * np.cos(self._arg(t))

    def accelerations(self, t):
        """Joint accelerations [rad/s²] at times ``t`` [s]."""
        return -self.amplitudes_rad * (2 * np.pi * self.frequency_hz) ** 2 * np.sin(self._arg(t))

    def scaled(self, amplitude_scale=1.0, frequency_hz=None):
        """The same drive with its amplitudes times ``amplitude_scale`` and, when given, another
        frequency [Hz]."""
        return HarmonicDrive(self.amplitudes_rad * amplitude_scale, self.phases_rad,
                             self.frequency_hz if frequency_hz is None else frequency_hz,
                             self.offsets_rad)
