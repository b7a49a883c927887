"""A scenario's desired joint motion, without Drake: the species' harmonic drive (eq. 3,
Table 5.1) or its discretized body wave as a periodic table of joint angles, the smooth-step
ramp that fades it in, and ``desired_trajectory``, the one a scenario asks for (with its
amplitude scale and frequency, checked against the ±90° joint limits). The Drake system that
plays it is ``trajectory_source.WaveTrajectorySource``."""

import numpy as np

from fishdrake.kinematics import discretize, period_times
from fishdrake.species import get_species
from fishdrake.waves import HarmonicDrive

TRAJECTORY_KINDS = ("harmonic", "wave")


class PeriodicJointTable:
    """θ(t) and θ̇(t) of one period sampled uniformly, interpolated with cubic Hermite
    splines (which use the samples' analytic θ̇, so the interpolant is C¹ and periodic)."""

    def __init__(self, times, theta, theta_dot, period_s):
        self.period_s = float(period_s)
        self.times = np.asarray(times, dtype=float)
        self.theta = np.asarray(theta, dtype=float)
        self.theta_dot = np.asarray(theta_dot, dtype=float)
        self.num_joints = self.theta.shape[1]
        self._dt = self.period_s / len(self.times)

    def _segment(self, t):
        phase = np.mod(t, self.period_s) / self._dt
        k = np.minimum(np.floor(phase).astype(int), len(self.times) - 1)
        s = (phase - k)[..., None]  # one column for the joints, so t may be an array of times
        return k, (k + 1) % len(self.times), s

    def positions(self, t):
        """Joint angles [rad] at times ``t`` [s]: cubic Hermite between the table's samples,
        periodic."""
        k, k1, s = self._segment(t)
        h00, h10, h01, h11 = 2 * s**3 - 3 * s**2 + 1, s**3 - 2 * s**2 + s, -2 * s**3 + 3 * s**2, s**3 - s**2
        # Unwrapped step so a joint crossing ±π interpolates the short way.
        step = (self.theta[k1] - self.theta[k] + np.pi) % (2 * np.pi) - np.pi
        return (h00 * self.theta[k] + h10 * self._dt * self.theta_dot[k]
                + h01 * (self.theta[k] + step) + h11 * self._dt * self.theta_dot[k1])

    def velocities(self, t):
        """Joint angular velocities [rad/s] at times ``t`` [s], the Hermite interpolant's
        derivative."""
        k, k1, s = self._segment(t)
        d00, d10, d01, d11 = 6 * s**2 - 6 * s, 3 * s**2 - 4 * s + 1, -6 * s**2 + 6 * s, 3 * s**2 - 2 * s
        step = (self.theta[k1] - self.theta[k] + np.pi) % (2 * np.pi) - np.pi
        return (d00 * self.theta[k] / self._dt + d10 * self.theta_dot[k]
                + d01 * (self.theta[k] + step) / self._dt + d11 * self.theta_dot[k1])


def wave_joint_table(wave, link_lengths, samples=200, base="follow"):
    """The discretized wave's servo angles over one period, ready to interpolate."""
    times = period_times(wave, samples)
    chain = discretize(wave, link_lengths, times, base=base)
    return PeriodicJointTable(times, chain.theta, chain.theta_dot, wave.period_s)


def smooth_ramp(t, ramp_s):
    """(s, ṡ) of the smooth-step 3τ² − 2τ³, τ = t/ramp_s, that fades a drive in; (0, 0)
    before t = 0, (1, 0) from ramp_s on. ``t`` may be an array of times (floats for one)."""
    t = np.asarray(t, dtype=float)
    if ramp_s == 0.0:
        s, s_dot = np.ones_like(t), np.zeros_like(t)
    else:
        tau = np.clip(t / ramp_s, 0.0, 1.0)
        s, s_dot = 3 * tau**2 - 2 * tau**3, (6 * tau - 6 * tau**2) / ramp_s
    return (float(s), float(s_dot)) if t.ndim == 0 else (s, s_dot)


def ramped_state(trajectory, ramp_s, t):
    """(θ, θ̇) [rad, rad/s] of ``trajectory`` at t, faded in over the first ``ramp_s`` s;
    for an array of K times, a (K, 2N) array."""
    theta, theta_dot = np.asarray(trajectory.positions(t)), np.asarray(trajectory.velocities(t))
    scale, scale_dot = (np.asarray(x)[..., None] for x in smooth_ramp(t, ramp_s))  # one column for the joints
    return np.concatenate([scale * theta, scale * theta_dot + scale_dot * theta], axis=-1)


def desired_trajectory(scenario):
    """The species' drive (harmonic, Table 5.1; or the scenario's own ``drive``) or its
    discretized wave, with the scenario's amplitude scale and frequency applied."""
    species = get_species(scenario.species)
    if scenario.trajectory == "harmonic":
        drive = species.drive
        if scenario.drive is not None:  # the scenario's own drive (validate_scenario checks it)
            d = scenario.drive
            drive = HarmonicDrive.from_degrees(d.amplitudes_deg, d.phases_deg, d.frequency_hz,
                                               d.offsets_deg or None)
        if drive.num_joints != len(scenario.tail.link_lengths_m):
            raise ValueError(f"the {species.name} drive has {drive.num_joints} joints but the tail has "
                             f"{len(scenario.tail.link_lengths_m)} links; use trajectory: wave")
        drive = drive.scaled(scenario.amplitude_scale, scenario.frequency_hz)
        _check_joint_range(np.abs(drive.offsets_rad) + np.abs(drive.amplitudes_rad), scenario)
        return drive
    wave = species.wave
    if scenario.frequency_hz is not None:
        import dataclasses
        wave = dataclasses.replace(wave, frequency_hz=scenario.frequency_hz)
    table = wave_joint_table(wave, scenario.tail.link_lengths_m, base=scenario.discretization_base)
    table.theta = table.theta * scenario.amplitude_scale
    table.theta_dot = table.theta_dot * scenario.amplitude_scale
    _check_joint_range(np.abs(table.theta).max(axis=0), scenario)
    return table


def _check_joint_range(peaks_rad, scenario):
    """Refuses a drive the ±90° joint limits would clip (it would be run clamped)."""
    limit = np.pi / 2
    worst = int(np.argmax(peaks_rad))
    if peaks_rad[worst] > limit + 1e-9:
        largest = scenario.amplitude_scale * limit / peaks_rad[worst]
        raise ValueError(f"amplitude_scale = {scenario.amplitude_scale:g} drives joint {worst + 1} to "
                         f"{np.rad2deg(peaks_rad[worst]):.0f}°, beyond the ±90° joint limit; the largest "
                         f"scale for this drive is {largest:.2f}")
