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
from fishdrake.planar_dynamics import Dual, chain_inverse_dynamics, cos, mean, sin, value_of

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


# ----------------------------------------------------------------------------- the uncommanded harmonics

#: The motion's harmonics 2 … this that ``servo_response`` solves for (capped below K/2 of
#: the samples). The servos answer the effort's higher harmonics with harmonics of the
#: motion: on the thrust front's designs near the motor line the third is 1–2 % of the
#: first, and it moves the panels' mean drag along x by ~20 mN (8 % of the net thrust).
RESPONSE_HARMONICS = 9
#: Newton steps of ``servo_response`` (each one evaluation of the chain): the step's
#: Jacobian (the period-mean mass matrix and the back-EMF) leaves a contraction of ~0.25
#: per step on the thrust front, so 3 steps put the harmonics within ~1 % of their fixed
#: point (the net thrust within ~0.1 %).
RESPONSE_ITERATIONS = 3


def straight_mass_matrix(lengths, params):
    """The chain's joint-space mass matrix M (N, N) in its straight pose q = 0 (lengths an
    array or a Dual): column j is the inverse dynamics of a unit v̇_j at rest, without water.
    The Newton step's Jacobian in ``servo_response`` (the pose-mean M differs from it by the
    links' cos γ factors; the step converges with either)."""
    import dataclasses

    from fishdrake.planar_dynamics import chain_inverse_dynamics, value_of

    n = value_of(lengths).size
    dry = dataclasses.replace(params, enable_drag=False, virtual_mass_kg_m=0.0)
    tau = chain_inverse_dynamics(lengths, np.zeros((n, n)), np.zeros((n, n)), np.eye(n), dry).tau  # row j: v̇ = e_j
    if isinstance(tau, Dual):
        return Dual(tau.value.T, np.swapaxes(tau.deriv, 0, 1))
    return tau.T


def _size_of(*xs):
    return next((x.deriv.shape[-1] for x in xs if isinstance(x, Dual)), 0)


def _basis_times(basis, x):
    """basis (K, H) floats times x (H, N) (array or Dual): (K, N)."""
    if isinstance(x, Dual):
        return Dual(basis @ x.value, np.einsum("kh,hnm->knm", basis, x.deriv))
    return basis @ np.asarray(x, dtype=float)


def _batched_newton_step(orders, w, mass, gains, back_emf_nm_s, r_re, r_im):
    """J_k⁻¹ R_k for every harmonic k of ``orders`` (H,) at once: R (H, N) as (Re, Im), J_k =
    C(ikω) − (kω)² M₀ + i kω c as real 2N × 2N maps; w, M₀, R arrays or Duals (the step's
    derivative: J⁻¹(dR − dJ·J⁻¹R)). Returns (Re, Im) of the step, (H, N) each."""
    kp, ki, kd = si_gains(gains)
    n, h = kp.size, orders.size
    size = _size_of(w, mass, r_re, r_im)
    wv, wd = (w.value, w.deriv) if isinstance(w, Dual) else (float(w), np.zeros(size))
    mv, md = (mass.value, mass.deriv) if isinstance(mass, Dual) else (np.asarray(mass), np.zeros(np.shape(mass) + (size,)))
    k = orders.astype(float)[:, None, None]  # (H, 1, 1)
    eye = np.eye(n)
    re_v = np.diag(kp)[None] - (k * wv) ** 2 * mv[None]
    re_d = -(k[..., None] ** 2) * (2 * wv * wd * mv[None, ..., None] + wv * wv * md[None])
    integral = ki[None, :] / (orders[:, None] * wv) if np.any(ki) else np.zeros((h, n))
    integral_rate = ki[None, :] / (orders[:, None] * wv * wv) if np.any(ki) else np.zeros((h, n))
    diag_v = orders[:, None] * wv * (kd + back_emf_nm_s)[None, :] - integral  # (H, N)
    diag_d = (orders[:, None] * (kd + back_emf_nm_s)[None, :] + integral_rate)[..., None] * wd  # (H, N, M)
    im_v = diag_v[:, :, None] * eye[None]
    im_d = np.zeros((h, n, n, size))
    im_d[:, np.arange(n), np.arange(n)] = diag_d
    jv = np.concatenate([np.concatenate([re_v, -im_v], axis=2), np.concatenate([im_v, re_v], axis=2)], axis=1)
    jd = np.concatenate([np.concatenate([re_d, -im_d], axis=2), np.concatenate([im_d, re_d], axis=2)], axis=1)
    rv_re, rd_re = (r_re.value, r_re.deriv) if isinstance(r_re, Dual) else (np.asarray(r_re), np.zeros((h, n, size)))
    rv_im, rd_im = (r_im.value, r_im.deriv) if isinstance(r_im, Dual) else (np.asarray(r_im), np.zeros((h, n, size)))
    rv = np.concatenate([rv_re, rv_im], axis=1)  # (H, 2N)
    delta = np.linalg.solve(jv, rv[..., None])[..., 0]
    if size == 0:
        return delta[:, :n], delta[:, n:]
    rd = np.concatenate([rd_re, rd_im], axis=1)  # (H, 2N, M)
    dd = np.linalg.solve(jv, rd - np.einsum("hijm,hj->him", jd, delta))
    return Dual(delta[:, :n], dd[:, :n]), Dual(delta[:, n:], dd[:, n:])


def servo_response(lengths, q1, v1, a1, psi, frequency_hz, params, gains, back_emf_nm_s=BACK_EMF_NM_S,
                   harmonics=RESPONSE_HARMONICS, iterations=RESPONSE_ITERATIONS, start=None):
    """The periodic joint motion the servos produce when the command makes its first
    harmonic θ₁ (q1, v1, a1 (K, N) at the phases psi (K,) of one period, arrays or Duals):
    θ = θ₁ + Σ_{k=2…H} Im(Θ_k e^{ikψ}), with Θ_k the motion's answer to the effort's k-th
    harmonic. The command has no k-th harmonic, so there the servo law reads
    U_k(θ) = −C(ikω) Θ_k (C(iΩ) = k_p + i(Ω k_d − k_i/Ω)), with U_k the k-th harmonic of the
    effort u = τ(θ) + c θ̇ of the chain's inverse dynamics on the whole motion. The
    residual R_k = C(ikω) Θ_k + U_k(θ) is driven to zero by ``iterations`` Newton steps whose
    Jacobian is C(ikω) − (kω)² M₀ + i kω c (M₀ the straight chain's mass matrix); the steps
    are evaluated on Duals, so the derivatives are those of the iterate. ``start``: the
    harmonics (Re Θ_k, Im Θ_k) (H, N) floats the steps start from (``response_harmonics``;
    default 0), a fixed point near which fewer steps reach it.
    Returns (q, v, v̇) (K, N) and the chain's loads on it (``ChainLoads``)."""
    return _response(lengths, q1, v1, a1, psi, frequency_hz, params, gains, back_emf_nm_s, harmonics, iterations,
                     start)[:4]


def response_harmonics(lengths, q1, v1, a1, psi, frequency_hz, params, gains, back_emf_nm_s=BACK_EMF_NM_S,
                       harmonics=RESPONSE_HARMONICS, iterations=2 * RESPONSE_ITERATIONS):
    """The harmonics (Re Θ_k, Im Θ_k) (H, N) of ``servo_response``'s motion beyond the first
    (floats in; ``iterations`` Newton steps from 0): a ``start`` for it near this motion."""
    return _response(lengths, q1, v1, a1, psi, frequency_hz, params, gains, back_emf_nm_s, harmonics, iterations,
                     None)[4]


def _response(lengths, q1, v1, a1, psi, frequency_hz, params, gains, back_emf_nm_s, harmonics, iterations, start):
    """servo_response's steps; returns (q, v, v̇, loads, (Re Θ, Im Θ) of the last iterate)."""
    psi = np.asarray(psi, dtype=float)
    n = value_of(q1).shape[1]
    top = min(int(harmonics), psi.size // 2 - 1)
    orders = np.arange(2, top + 1)
    kp, ki, kd = si_gains(gains)
    if isinstance(frequency_hz, Dual):
        frequency_hz = Dual(frequency_hz.value.reshape(()), frequency_hz.deriv.reshape(frequency_hz.deriv.shape[-1:]))
    w = frequency_hz * (2 * np.pi)
    if orders.size == 0 or iterations <= 0:
        return q1, v1, a1, chain_inverse_dynamics(lengths, q1, v1, a1, params), None
    mass = straight_mass_matrix(lengths, params)
    sines, cosines = np.sin(np.outer(psi, orders)), np.cos(np.outer(psi, orders))  # (K, H)
    project_s, project_c = sines.T * (2.0 / psi.size), cosines.T * (2.0 / psi.size)  # (H, K)
    c_im = w * np.outer(orders, kd)
    if np.any(ki):
        c_im = c_im - (1.0 / w) * np.outer(1.0 / orders, ki)
    k1, k2 = orders[:, None].astype(float), (orders**2)[:, None].astype(float)

    def motion(re, im):
        return (q1 + _basis_times(sines, re) + _basis_times(cosines, im),
                v1 + (_basis_times(cosines, re * k1) - _basis_times(sines, im * k1)) * w,
                a1 - (_basis_times(sines, re * k2) + _basis_times(cosines, im * k2)) * (w * w))

    re = im = np.zeros((orders.size, n))  # θ_k = Re Θ_k sin kψ + Im Θ_k cos kψ, (H, N)
    q, v, a = q1, v1, a1
    if start is not None:
        re, im = (np.asarray(x, dtype=float) for x in start)
        if re.shape != (orders.size, n) or im.shape != (orders.size, n):
            raise ValueError(f"start: harmonics of shape {re.shape}, {im.shape}; need ({orders.size}, {n}) each")
        q, v, a = motion(re, im)
    for step in range(iterations + 1):
        chain = chain_inverse_dynamics(lengths, q, v, a, params)
        if step == iterations:
            break
        effort = chain.tau + v * back_emf_nm_s
        u_re, u_im = _basis_times(project_s, effort), _basis_times(project_c, effort)
        r_re = re * kp - im * c_im + u_re  # (k_p + i c_im)(Re + i Im) + U, per harmonic
        r_im = im * kp + re * c_im + u_im
        d_re, d_im = _batched_newton_step(orders, w, mass, gains, back_emf_nm_s, r_re, r_im)
        re, im = re - d_re, im - d_im
        q, v, a = motion(re, im)
    return q, v, a, chain, (value_of(re), value_of(im))
