"""Hydrodynamic loads on the tail: pure functions, SI units (thesis §3.2.2, eq. 19–21).

The Drake systems that apply them to the plant are in ``fishdrake.forces``.
"""

import math

import numpy as np

WATER_DENSITY_KG_M3 = 997.0  # Table 3.4


def virtual_mass_per_length(fin_width_m=0.1886, rho=WATER_DENSITY_KG_M3, beta=1.0):
    """Lighthill's virtual (added) mass per unit length at the tail's end, eq. (21):
    m = π ρ b² β / 4 [kg/m], b the span of the trailing edge (the caudal fin's width,
    Table 4.1) and β ≈ 1 the added-mass coefficient."""
    for name, value in (("fin_width_m", fin_width_m), ("rho", rho), ("beta", beta)):
        if not np.isfinite(value) or value <= 0:
            raise ValueError(f"{name} must be finite and > 0, got {value!r}")
    return np.pi * rho * fin_width_m**2 * beta / 4.0


def fin_width_for_virtual_mass(virtual_mass_kg_m, rho=WATER_DENSITY_KG_M3, beta=1.0):
    """The trailing-edge span b that gives virtual mass ``virtual_mass_kg_m`` (eq. 21 inverted)."""
    return np.sqrt(4.0 * np.asarray(virtual_mass_kg_m) / (np.pi * rho * beta))


THRUST_FORMS = ("thesis", "full_w", "large_amplitude")
#: How eq. (20)'s ∂h/∂t is read on the moving tail (the thesis does not say): "material",
#: the lateral velocity of the trailing edge itself (the tip as a material point), or
#: "eulerian", the rate of change of the body curve's lateral displacement at the fixed
#: abscissa where the trailing edge is, ∂h/∂t|_x = ẏ_tip − tan γ·ẋ_tip (the tip's own motion
#: along x taken out). On Table 5.1's drives their mean squares differ 2.2× (trevally),
#: 4.2× (butterfish) and 1.06× (boxfish).
DH_DT_READINGS = ("material", "eulerian")
#: How the systems of ``fishdrake.forces`` evaluate ``tail_loads`` each step: "compiled"
#: (``fishdrake.loads_kernel``, the same operations compiled by numba) or "python" (this
#: module's functions, the reference).
LOADS_KERNELS = ("compiled", "python")


def lighthill_thrust(dh_dt, dh_dx, forward_speed, virtual_mass_kg_m, form="thesis"):
    """Instantaneous reactive thrust at the tail's end [N], small-amplitude forms.

    ``form="thesis"`` (default): the integrand of eq. (20),

        T = (m/2)·((∂h/∂t)² − U²(∂h/∂x)²).

    ``form="full_w"``: eq. (20) with the full lateral velocity of the water displaced,
    w = ∂h/∂t + U ∂h/∂x, in place of ∂h/∂t:

        T = (m/2)·(w² − U²(∂h/∂x)²).

    Note for users choosing between them: Lighthill's reactive force m·w·∂h/∂t − (m/2)·w²
    equals the thesis form identically (expand it), so the thesis form is Lighthill's
    result; the full-w form adds m·U·∂h/∂t·∂h/∂x + (m/2)U²(∂h/∂x)², which for a wave
    travelling at V moves the zero-thrust speed from U = V to U = V/2. Offered because the
    design asks for the comparison; tethered (U = 0) the two agree. The large-amplitude
    form is ``large_amplitude_thrust`` (it needs the trailing edge's angle)."""
    if form not in THRUST_FORMS[:2]:
        raise ValueError(f"thrust form must be one of {THRUST_FORMS[:2]} here (large_amplitude: "
                         f"large_amplitude_thrust), got {form!r}")
    h_t = np.asarray(dh_dt, dtype=float)
    h_x = np.asarray(dh_dx, dtype=float)
    w = h_t if form == "thesis" else h_t + forward_speed * h_x
    return 0.5 * virtual_mass_kg_m * (w**2 - forward_speed**2 * h_x**2)


def lighthill_thrust_scalar(dh_dt, dh_dx, forward_speed, virtual_mass_kg_m, form="thesis"):
    """``lighthill_thrust`` for one sample, in plain floats (the systems' hot path)."""
    w = dh_dt if form == "thesis" else dh_dt + forward_speed * dh_dx
    return 0.5 * virtual_mass_kg_m * (w * w - forward_speed * forward_speed * dh_dx * dh_dx)


def large_amplitude_thrust(normal_velocity, lateral_velocity, heading, virtual_mass_kg_m):
    """Lighthill's (1971) large-amplitude reactive thrust at the trailing edge [N]:

        T = m·[w·ẏ_e − ½·w²·cos γ]

    with w the trailing edge's velocity normal to the tail relative to the water, ẏ_e its
    lateral velocity relative to the water and γ the tail's angle to the swimming axis.
    For γ → 0 (w → ∂h/∂t + U ∂h/∂x, ẏ_e → ∂h/∂t) it is the thesis's eq. (20) exactly."""
    return virtual_mass_kg_m * (normal_velocity * lateral_velocity
                                - 0.5 * normal_velocity * normal_velocity * math.cos(heading))


def reactive_lateral_force(normal_velocity, tangential_velocity, heading, virtual_mass_kg_m):
    """The lateral (y) part of Lighthill's (1971) reactive force on the body at its trailing
    edge [N], the momentum the water carries off into the wake:

        F = m·w·u·n̂ − ½·m·w²·τ̂,   F_y = m·(w·u·cos γ − ½·w²·sin γ),

    with τ̂ = (cos γ, sin γ) the tail's direction (head to tail), n̂ = (−sin γ, cos γ), and
    u, w the trailing edge's tangential and normal velocity relative to the water. Its x
    part, −F_x = m·(w·u·sin γ + ½·w²·cos γ), is ``large_amplitude_thrust`` (the same T,
    written with the lateral velocity ẏ_e = u sin γ + w cos γ), so the thrust and this force
    are one vector with one m. Its period mean is zero on a symmetric gait; it is what makes
    a free body sway and yaw (recoil). Lighthill's added-momentum term −d/dt ∫ m w n̂ ds (zero
    in the mean) is not included: m is known at the trailing edge only, as in eq. (21)."""
    return virtual_mass_kg_m * (normal_velocity * tangential_velocity * math.cos(heading)
                                - 0.5 * normal_velocity * normal_velocity * math.sin(heading))


def trailing_edge_force(tip_velocity_rel, heading, flow_x, virtual_mass_kg_m, form="thesis",
                        reading="material"):
    """The reactive force at the trailing edge as a vector: (T [N] along the swimming
    direction −x, F_y [N] along y, ∂h/∂t [m/s], w [m/s]). T is ``trailing_edge_thrust``'s
    (eq. 20's form or Lighthill's large-amplitude one, per ``form``); F_y is
    ``reactive_lateral_force``, Lighthill's large-amplitude lateral part, for every
    ``form`` (the small-amplitude forms differ from it only in the axial part)."""
    thrust, dh_dt, w = trailing_edge_thrust(tip_velocity_rel, heading, flow_x, virtual_mass_kg_m, form, reading)
    u = tip_velocity_rel[0] * math.cos(heading) + tip_velocity_rel[1] * math.sin(heading)
    return thrust, reactive_lateral_force(w, u, heading, virtual_mass_kg_m), dh_dt, w


def trailing_edge_thrust(tip_velocity_rel, heading, flow_x, virtual_mass_kg_m, form="thesis",
                         reading="material"):
    """The reactive thrust at the trailing edge from its velocity relative to the water
    ``tip_velocity_rel`` (v_x, v_y) in the rig frame (x from head to tail) [m/s], the last
    link's angle γ = ``heading`` [rad] and the oncoming flow U = ``flow_x`` [m/s].

    ``reading`` (``DH_DT_READINGS``) picks the trailing-edge point whose lateral velocity
    is ∂h/∂t: the material tip, or the point of the body curve at the tip's abscissa held
    fixed (it slides along the tail, so its x velocity in the rig is zero and its lateral
    velocity is v_y − tan γ·(v_x + U)). The normal velocity w is the same for both (a
    sliding point moves along the tail, not across it). ∂h/∂x = tan γ. ``form``:
    ``THRUST_FORMS``. Returns (T [N], ∂h/∂t [m/s], w [m/s])."""
    c, s = math.cos(heading), math.sin(heading)
    vx, vy = tip_velocity_rel
    if reading == "eulerian":
        vy = vy - s / max(c, 1e-3) * (vx + flow_x)  # the tip's own speed along x, ẋ = v_x + U, taken out
    elif reading != "material":
        raise ValueError(f"dh_dt reading must be one of {DH_DT_READINGS}, got {reading!r}")
    w = -vx * s + tip_velocity_rel[1] * c
    if form == "large_amplitude":
        return large_amplitude_thrust(w, vy, heading, virtual_mass_kg_m), vy, w
    dh_dx = s / max(c, 1e-3)  # tan γ_N; the link never turns past ±90°
    return lighthill_thrust_scalar(vy, dh_dx, flow_x, virtual_mass_kg_m, form), vy, w


def lighthill_mean_thrust(tip_lateral_velocity, virtual_mass_per_length, forward_speed=0.0,
                          tip_slope=None, form="thesis"):
    """Mean thrust of eq. (20) from samples of the tip's lateral velocity ∂h/∂t [m/s]
    (and slope ∂h/∂x, needed when U ≠ 0) taken uniformly over whole periods [N].

    This is the thesis's semi-empirical method (§5.1) when the velocity comes from the
    measured tip displacement."""
    v = np.asarray(tip_lateral_velocity, dtype=float)
    if v.size == 0:
        raise ValueError("no tip-velocity samples given")
    if tip_slope is None:
        if forward_speed != 0.0:
            raise ValueError("tip_slope is needed when forward_speed ≠ 0")
        tip_slope = np.zeros_like(v)
    return float(np.mean(lighthill_thrust(v, tip_slope, forward_speed, virtual_mass_per_length, form)))


def traveling_wave_mean_thrust(virtual_mass_kg_m, amplitude_m, omega_rad_s, wave_number_rad_m,
                               forward_speed):
    """Closed-form mean thrust of eq. (20) for h = A cos(k x − ω t) at the tip:
    the means of (∂h/∂t)² and (∂h/∂x)² are A²ω²/2 and A²k²/2, so
    T = (m A²/4)(ω² − U² k²)."""
    return virtual_mass_kg_m * amplitude_m**2 / 4.0 * (omega_rad_s**2 - forward_speed**2 * wave_number_rad_m**2)


def quadratic_drag(v_rel_W, axis_W, normal_area_m2, axial_area_m2, normal_cd, axial_cd,
                   rho=WATER_DENSITY_KG_M3):
    """Drag of a slender panel, eq. (19) split into its normal and axial parts [N]:

        F = −½ ρ (C_n S_n |v_n| v_n + C_a S_a |v_a| v_a)

    ``v_rel_W`` (…, 3) is the panel's velocity relative to the water and ``axis_W``
    (…, 3) its unit axial direction, both in the world frame; the normal part is the
    rest of the relative velocity. Each part opposes its own component, so the force
    never does positive work against the relative motion."""
    v = np.asarray(v_rel_W, dtype=float)
    axis = np.asarray(axis_W, dtype=float)
    v_axial = np.sum(v * axis, axis=-1, keepdims=True) * axis
    v_normal = v - v_axial
    speed_n = np.linalg.norm(v_normal, axis=-1, keepdims=True)
    speed_a = np.linalg.norm(v_axial, axis=-1, keepdims=True)
    return -0.5 * rho * (normal_cd * normal_area_m2 * speed_n * v_normal
                         + axial_cd * axial_area_m2 * speed_a * v_axial)


def _poly_integrals(a, b, p, q):
    """∫_p^q u² ds, ∫_p^q s·u² ds and ∫_p^q u³ ds for u = a + b·s."""
    d1, d2, d3, d4 = q - p, (q * q - p * p), (q**3 - p**3), (q**4 - p**4)
    u2 = a * a * d1 + a * b * d2 + b * b * d3 / 3.0
    su2 = a * a * d2 / 2.0 + 2.0 * a * b * d3 / 3.0 + b * b * d4 / 4.0
    u3 = a**3 * d1 + 1.5 * a * a * b * d2 + a * b * b * d3 + b**3 * d4 / 4.0
    return u2, su2, u3


def planar_panel_drag(v_o, omega, heading, start_m, end_m, normal_area_m2, axial_area_m2,
                      normal_cd, axial_cd, rho=WATER_DENSITY_KG_M3):
    """Eq. (19) integrated exactly along a straight panel moving in the plane.

    The panel lies on its body's x axis from s = start to s = end (ℓ = end − start);
    the body origin moves at ``v_o`` = (vx, vy) relative to the water and turns at
    ``omega`` [rad/s]; ``heading`` is the body x axis' angle in W. Along the panel the
    axial velocity v_a = v_o·e is constant and the normal velocity u(s) = v_o·n + ω s is
    linear, so with strip theory (each length ds carries S/ℓ·ds of area)

        F_n = −½ρ C_n (S_n/ℓ) ∫ |u| u ds,   τ_z = −½ρ C_n (S_n/ℓ) ∫ s |u| u ds,
        F_a = −½ρ C_a S_a |v_a| v_a,

    evaluated in closed form by splitting the span where u changes sign (on each piece
    |u|u = ±u², a polynomial). Returns (f_x, f_y, τ_z about the body origin, power on the
    relative motion) [N, N, N·m, W]; the power is −½ρ(C_n S_n/ℓ ∫|u|³ ds + C_a S_a |v_a|³) ≤ 0.
    """
    c, s = math.cos(heading), math.sin(heading)
    vx, vy = v_o
    v_axial = vx * c + vy * s
    a = -vx * s + vy * c  # normal velocity at the body origin
    length = end_m - start_m
    root = -a / omega if omega != 0.0 else start_m
    if start_m < root < end_m:  # u changes sign inside: |u|u = ±u² on each side of the root
        inner_u2, inner_su2, inner_u3 = _poly_integrals(a, omega, start_m, root)
        outer_u2, outer_su2, outer_u3 = _poly_integrals(a, omega, root, end_m)
        sign = 1.0 if a + omega * 0.5 * (start_m + root) >= 0.0 else -1.0
        int_u2, int_su2, int_u3 = (sign * (inner_u2 - outer_u2), sign * (inner_su2 - outer_su2),
                                   sign * (inner_u3 - outer_u3))
    else:
        sign = 1.0 if a + omega * 0.5 * (start_m + end_m) >= 0.0 else -1.0
        int_u2, int_su2, int_u3 = _poly_integrals(a, omega, start_m, end_m)
        int_u2, int_su2, int_u3 = sign * int_u2, sign * int_su2, sign * int_u3
    kn = 0.5 * rho * normal_cd * normal_area_m2 / length
    ka = 0.5 * rho * axial_cd * axial_area_m2
    f_normal = -kn * int_u2
    f_axial = -ka * abs(v_axial) * v_axial
    torque = -kn * int_su2
    power = -kn * int_u3 + f_axial * v_axial
    return (f_axial * c - f_normal * s, f_axial * s + f_normal * c, torque, power)


def chain_link_motion(link_lengths, q, v):
    """Planar kinematics of a serial chain of links turning about z (the tail's joints):
    per link i its heading γ_i = Σ_{j≤i} q_j, its origin (joint i) o_i and that origin's
    velocity, and its angular rate ω_i = Σ_{j≤i} v_j. Joint 0 sits at the origin.

    Returns lists (γ, ω, o = [(x, y)], v_o = [(vx, vy)]) of plain floats [rad, rad/s, m,
    m/s] — the hot path's form; ``kinematics.planar_chain_points`` is the array form."""
    heading = omega = x = y = vx = vy = 0.0
    gammas, omegas, origins, velocities = [], [], [], []
    for length, qi, vi in zip(link_lengths, q, v):
        heading += qi
        omega += vi
        gammas.append(heading)
        omegas.append(omega)
        origins.append((x, y))
        velocities.append((vx, vy))
        c, s = math.cos(heading), math.sin(heading)
        x, y = x + length * c, y + length * s
        vx, vy = vx - length * s * omega, vy + length * c * omega
    return gammas, omegas, origins, velocities


def tail_loads(link_lengths, q, v, flow_xy, panels, virtual_mass_kg_m, form="thesis",
               rho=WATER_DENSITY_KG_M3, apply_drag=True, yaw_rate=0.0, reading="material", lateral_force=True):
    """All hydrodynamic loads on the planar tail in one evaluation: eq. (19) drag on each
    panel (``planar_panel_drag``) and the reactive (Lighthill) thrust at the trailing edge
    (``trailing_edge_thrust``: eq. 20's small-amplitude form or Lighthill's large-amplitude
    one, ∂h/∂t read as ``reading``), applied along the swimming direction −x_W, mapped onto
    the joints. The reactive term is the fin's normal force on the water: the fin's panel
    should carry no eq. (19) normal drag (``HydroConfig.fin_normal_cd`` 0), only its skin
    friction. With ``lateral_force`` (default) the reactive force's lateral part
    (``reactive_lateral_force``, zero in the mean, the same m) is applied at the trailing
    edge too; false: the thrust alone, as in the thesis.

    ``panels``: (link index, start, end, normal area, axial area, C_n, C_a) per panel;
    ``flow_xy``: the water's velocity relative to the rig in W [m/s]; ``yaw_rate`` r
    [rad/s]: the rig (the swimming body) turning about joint 1's axis, so a point p of
    the tail moves through the water at r ẑ × p on top of its motion in the rig (the
    rig is treated as inertial otherwise: no fictitious forces on the links). Returns
    (τ per joint [N·m] (without the drag when ``apply_drag`` is false), the resultant of
    those loads on the tail (F_x, F_y, M_z about joint 1's axis) in W [N, N, N·m],
    per-panel (f_x, f_y, τ_z about the link origin, power) [N, N, N·m, W], T [N], tip
    (x, y, ẋ, ẏ) [m, m/s]).

    The joint torques are the transpose of the chain's planar Jacobian applied to every
    load: a force f at p on link i gives joint j ≤ i the torque ((p − o_j) × f)_z, and a
    moment τ_z gives it τ_z. Summed from the tip inwards, with F_{≥j} and M_{≥j} the force
    and the moment about the origin of all loads on links j…N−1,
    τ_j = M_{≥j} − (o_j × F_{≥j})_z — O(N + P) for N joints and P panels."""
    gammas, omegas, origins, velocities = chain_link_motion(link_lengths, q, v)
    n = len(gammas)
    flow_x, flow_y = flow_xy
    link_fx, link_fy, link_mz = [0.0] * n, [0.0] * n, [0.0] * n  # per link, moment about the origin
    drag = []
    for i, start, end, normal_area, axial_area, normal_cd, axial_cd in panels:
        vx, vy = velocities[i]
        ox, oy = origins[i]
        load = planar_panel_drag((vx - yaw_rate * oy - flow_x, vy + yaw_rate * ox - flow_y), omegas[i] + yaw_rate,
                                 gammas[i], start, end, normal_area, axial_area, normal_cd, axial_cd, rho)
        drag.append(load)
        if apply_drag:
            fx, fy = load[0], load[1]
            link_fx[i] += fx
            link_fy[i] += fy
            link_mz[i] += load[2] + ox * fy - oy * fx
    last, length = n - 1, link_lengths[-1]
    c, s = math.cos(gammas[last]), math.sin(gammas[last])
    ox, oy = origins[last]
    tip = (ox + length * c, oy + length * s,
           velocities[last][0] - omegas[last] * length * s, velocities[last][1] + omegas[last] * length * c)
    # The tip through the water: its motion in the rig, the body's turn r ẑ × p, the flow.
    thrust, lateral = trailing_edge_force((tip[2] - yaw_rate * tip[1] - flow_x, tip[3] + yaw_rate * tip[0] - flow_y),
                                          gammas[last], flow_x, virtual_mass_kg_m, form, reading)[:2]
    if not lateral_force:
        lateral = 0.0
    link_fx[last] -= thrust  # (−T, F_y) at the tip
    link_fy[last] += lateral
    link_mz[last] += tip[1] * thrust + tip[0] * lateral  # (p_T × (−T, F_y))_z
    tau = [0.0] * n
    fx = fy = mz = 0.0
    for j in range(last, -1, -1):
        fx += link_fx[j]
        fy += link_fy[j]
        mz += link_mz[j]
        ox, oy = origins[j]
        tau[j] = mz - (ox * fy - oy * fx)
    return tau, (fx, fy, mz), drag, thrust, tip
