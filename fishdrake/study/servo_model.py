"""The servos' closed loop in the study: the command that makes the XM430's position law
produce a given periodic joint motion on the chain's dynamics.

The XM430 law (``fishdrake.servo``) in SI units, joint by joint, with e = g − θ the goal's
error and c = τ_stall/ω_no-load the back-EMF slope:

    τ = clamp(k_p e + k_i ∫e dt + k_d ė, ±τ_stall) − c θ̇

(k_p, k_i, k_d: ``controllers.dynamixel_to_si_gains`` of the Dynamixel P, I, D). A motion θ(t)
of the chain needs the torques τ(t) of its inverse dynamics (``planar_dynamics``), so the
servo must produce the effort u = τ + c θ̇. Inside the clamp (|u| < τ_stall, which the motor
line constraint |τ|/τ_stall + |θ̇|/ω₀ ≤ 0.99 guarantees) the law is linear in e, and at each
harmonic k of the motion's frequency ω the error is E_k = U_k / (k_p + i(kω k_d − k_i/(kω))).

Formulation (harmonic balance at the drive's harmonic). The design variables stay the
motion's harmonics (A, φ) with the lengths and the frequency; the command is their image
under this exact inverse, G = Θ + U₁ / C(iω) with Θ = A e^{iφ} and U₁ the first harmonic of
the effort (with k_i = 0 also the mean, g₀ = U₀/k_p). At fixed lengths and frequency this is
one-to-one between the motion's and the command's harmonics, so optimizing over the motion
is optimizing over the command, with the thrust, torques and motor line evaluated on the
motion the servos produce and with the exact derivatives of ``planar_dynamics``' duals. The
rig's command is one harmonic per joint: the effort's higher harmonics (a few per cent of
the first near the motor line) are left uncommanded, and the motion's response to them is
the formulation's one approximation (``effort_harmonic_residual`` says how large it is).
Why this rather than a periodic transcription of the closed loop: it keeps the problem at
3N + 1 variables with the constraints the study already has (the clamp is the motor line),
and the command it returns is what the swim diagram and the rig take (one harmonic).
"""

import numpy as np

from fishdrake import servo
from fishdrake.planar_dynamics import Dual, cos, mean, sin

#: The servos' gains for an N-link tail (Dynamixel P, I, D), as the swim diagram's validation
#: runs them: Table 3.3's motor 1 and 2 gains (P 800) on every joint but the last, motor 3's
#: (P 3000, D 250) on the last.
DEFAULT_BODY_GAINS = (800, 0, 0)
DEFAULT_TIP_GAINS = (3000, 0, 250)


def default_gains(num_links):
    """(P, I, D) per joint of an N-link tail: DEFAULT_BODY_GAINS, the last DEFAULT_TIP_GAINS."""
    return [DEFAULT_BODY_GAINS] * (int(num_links) - 1) + [DEFAULT_TIP_GAINS]


#: The back-EMF slope c = τ_stall / ω_no-load of the XM430's torque–speed line [N·m·s/rad].
BACK_EMF_NM_S = servo.STALL_TORQUE_NM / servo.NO_LOAD_SPEED_RAD_S


def si_gains(gains):
    """(k_p, k_i, k_d) arrays [N·m/rad, N·m/(rad·s), N·m·s/rad] of (P, I, D) per joint in
    Dynamixel units (each 0–16383, checked by ``servo.ServoGains``)."""
    from fishdrake.controllers import dynamixel_to_si_gains

    return tuple(np.asarray(g, dtype=float) for g in dynamixel_to_si_gains([servo.ServoGains(*g) for g in gains]))


def _first_harmonic(x, psi):
    """(sine, cosine) coefficients (N,) of x (K, N) sampled at the phases psi (K,) of one
    period: x ≈ mean + s sin ψ + c cos ψ (array or Dual)."""
    return mean(x * (2 * np.sin(psi))[:, None], 0), mean(x * (2 * np.cos(psi))[:, None], 0)


def command_phasor(effort, psi, amplitudes, phases, frequency_hz, gains):
    """The command's harmonic (real, imaginary parts of G = Θ + U₁/C(iω) in the basis
    θ = Im(Θ e^{iψ})) and its mean g₀, from the effort u = τ + c θ̇ (K, N) at the phases psi
    (K,), the motion's A, φ (N,) and f (arrays or Duals) and the gains (P, I, D) per joint."""
    kp, ki, kd = si_gains(gains)
    u_sin, u_cos = _first_harmonic(effort, psi)
    if isinstance(frequency_hz, Dual):
        frequency_hz = Dual(frequency_hz.value.reshape(()), frequency_hz.deriv.reshape(frequency_hz.deriv.shape[-1:]))
    w = frequency_hz * (2 * np.pi)
    c_im = w * kd - ki * (1.0 / w) if np.any(ki) else w * kd
    denominator = c_im * c_im + kp**2
    # (u_sin + i u_cos)(kp − i c_im) / |C|²
    e_re = (u_sin * kp + u_cos * c_im) / denominator
    e_im = (u_cos * kp - u_sin * c_im) / denominator
    g_re = amplitudes * cos(phases) + e_re
    g_im = amplitudes * sin(phases) + e_im
    offset = np.where(ki > 0, 0.0, 1.0) * (mean(effort, 0) / kp)
    return g_re, g_im, offset


def servo_command(drive, effort, psi, gains):
    """The command (a ``waves.HarmonicDrive`` of goal positions) that makes the servos with
    these gains produce ``drive`` (the motion) when it needs ``effort`` (K, N) at phases psi."""
    from fishdrake.waves import HarmonicDrive

    g_re, g_im, offset = command_phasor(effort, psi, drive.amplitudes_rad, drive.phases_rad,
                                        float(drive.frequency_hz[0]), gains)
    return HarmonicDrive(np.hypot(g_re, g_im), np.arctan2(g_im, g_re), float(drive.frequency_hz[0]), offset)


def effort_harmonic_residual(effort, psi):
    """RMS of the effort beyond its mean and first harmonic / the first harmonic's RMS,
    per joint: the part of u the one-harmonic command leaves uncommanded."""
    effort = np.asarray(effort, dtype=float)
    s, c = _first_harmonic(effort, psi)
    first = s * np.sin(psi)[:, None] + c * np.cos(psi)[:, None]
    rest = effort - effort.mean(axis=0) - first
    return np.sqrt(np.mean(rest**2, axis=0)) / np.maximum(np.sqrt((s**2 + c**2) / 2), 1e-15)
