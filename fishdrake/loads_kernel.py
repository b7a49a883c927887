"""The hydrodynamic loads of one step, compiled: ``hydrodynamics.tail_loads`` and the free
swimmer's body loads (``swim_dynamics.base_swim_state``, ``forebody_loads``,
``base_generalized_force``) as numba kernels that write a ``TailHydrodynamics`` ``loads``
vector in place.

The Python functions stay the reference: they are the readable physics, and
``tests/test_loads_kernel.py`` holds these kernels to them within 1e-12 over random states
of every thrust form and ∂h/∂t reading. The kernels repeat their operations in the same
order, so they agree to rounding. They exist because a Drake step calls the loads once,
from Python: the system's evaluation costs 18.7 µs (tethered) and 24.5 µs (free) with the
Python composition of plain floats, 6.9 µs and 9.0 µs with these kernels, whose own call is
about 1 µs (timeit of ``_calc_loads`` in a simulated context, December 2026).

numba compiles on the first call and keeps the machine code beside this file (or in its
user cache folder, ``NUMBA_CACHE_DIR``, where that is read-only; with neither writable it
compiles in every process). The first system built in a fresh installation waits about
2.5 s for the compile, once; every later process about 0.5 s to import numba and load the
cached code (measured here at a load average near 2). ``HydroConfig.loads_kernel`` =
"python" runs the reference instead.
"""

import math

import numpy as np
import numba

from fishdrake import hydrodynamics


def njit(function):
    """numba's ``njit`` with its on-disk cache; where no cache folder is writable (numba
    then refuses ``cache=True`` at decoration), compiled anew in each process instead."""
    try:
        return numba.njit(cache=True)(function)
    except RuntimeError:
        return numba.njit(function)


#: ``TailHydrodynamics``' thrust forms and readings as the kernels' integer codes.
FORM_CODES = {"thesis": 0, "full_w": 1, "large_amplitude": 2}
READING_CODES = {"material": 0, "eulerian": 1}


# The integrals of ``hydrodynamics.planar_panel_drag`` are the reference's own function,
# compiled (plain floats, no calls out): one source for both.
_poly_integrals = njit(hydrodynamics._poly_integrals)


@njit
def _panel_drag(vx, vy, omega, heading, start_m, end_m, normal_area_m2, axial_area_m2, normal_cd, axial_cd, rho):
    c, s = math.cos(heading), math.sin(heading)
    v_axial = vx * c + vy * s
    a = -vx * s + vy * c
    length = end_m - start_m
    root = -a / omega if omega != 0.0 else start_m
    if start_m < root < end_m:
        inner_u2, inner_su2, inner_u3 = _poly_integrals(a, omega, start_m, root)
        outer_u2, outer_su2, outer_u3 = _poly_integrals(a, omega, root, end_m)
        sign = 1.0 if a + omega * 0.5 * (start_m + root) >= 0.0 else -1.0
        int_u2 = sign * (inner_u2 - outer_u2)
        int_su2 = sign * (inner_su2 - outer_su2)
        int_u3 = sign * (inner_u3 - outer_u3)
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
    return f_axial * c - f_normal * s, f_axial * s + f_normal * c, torque, power


@njit
def _edge_force(vx, vy_material, heading, flow_x, virtual_mass_kg_m, form, reading, lateral_force):
    """(T, F_y) at the trailing edge: ``hydrodynamics.trailing_edge_force``'s thrust and, with
    ``lateral_force``, its lateral part (0 without), from one evaluation of the edge's angle."""
    c, s = math.cos(heading), math.sin(heading)
    w = -vx * s + vy_material * c
    lateral = 0.0
    if lateral_force:
        u = vx * c + vy_material * s
        lateral = virtual_mass_kg_m * (w * u * c - 0.5 * w * w * s)
    vy = vy_material
    if reading == 1:
        vy = vy - s / max(c, 1e-3) * (vx + flow_x)
    if form == 2:
        return virtual_mass_kg_m * (w * vy - 0.5 * w * w * c), lateral
    dh_dx = s / max(c, 1e-3)
    wt = vy if form == 0 else vy + flow_x * dh_dx
    return 0.5 * virtual_mass_kg_m * (wt * wt - flow_x * flow_x * dh_dx * dh_dx), lateral


@njit
def tail_loads_into(out, link_lengths, x, x_previous, extrapolation, flow_x, flow_y, yaw_rate, panels,
                    virtual_mass_kg_m, form, reading, rho, apply_drag, lateral_force):
    """``hydrodynamics.tail_loads`` for the joints' state ``x`` = (q, v) (2N), v taken at
    q's instant as v + ``extrapolation``·(v − v_prev) from ``x_previous`` (pass
    ``extrapolation`` 0 without one), written into ``out`` in ``TailHydrodynamics.layout``'s
    order: [τ (N) | T | tip (4) | drag (3P) | power | resultant (3)]. ``panels`` (P, 7):
    link index, start, end, normal area, axial area, C_n, C_a; ``form`` and ``reading``:
    ``FORM_CODES``, ``READING_CODES``."""
    n = link_lengths.shape[0]
    p_count = panels.shape[0]
    gammas = np.empty(n)
    omegas = np.empty(n)
    ox = np.empty(n)
    oy = np.empty(n)
    ovx = np.empty(n)
    ovy = np.empty(n)
    heading = omega = px = py = vx = vy = 0.0
    for i in range(n):
        vi = x[n + i]
        if extrapolation != 0.0:
            vi = vi + extrapolation * (vi - x_previous[n + i])
        heading += x[i]
        omega += vi
        gammas[i] = heading
        omegas[i] = omega
        ox[i] = px
        oy[i] = py
        ovx[i] = vx
        ovy[i] = vy
        c, s = math.cos(heading), math.sin(heading)
        length = link_lengths[i]
        px, py = px + length * c, py + length * s
        vx, vy = vx - length * s * omega, vy + length * c * omega
    link_fx = np.zeros(n)
    link_fy = np.zeros(n)
    link_mz = np.zeros(n)
    drag_start = n + 5
    power_sum = 0.0
    for k in range(p_count):
        i = int(panels[k, 0])
        fx, fy, tz, power = _panel_drag(ovx[i] - yaw_rate * oy[i] - flow_x, ovy[i] + yaw_rate * ox[i] - flow_y,
                                        omegas[i] + yaw_rate, gammas[i], panels[k, 1], panels[k, 2], panels[k, 3],
                                        panels[k, 4], panels[k, 5], panels[k, 6], rho)
        out[drag_start + 3 * k] = fx
        out[drag_start + 3 * k + 1] = fy
        out[drag_start + 3 * k + 2] = tz
        power_sum += power
        if apply_drag:
            link_fx[i] += fx
            link_fy[i] += fy
            link_mz[i] += tz + ox[i] * fy - oy[i] * fx
    last = n - 1
    length = link_lengths[last]
    c, s = math.cos(gammas[last]), math.sin(gammas[last])
    tip_x, tip_y = ox[last] + length * c, oy[last] + length * s
    tip_vx = ovx[last] - omegas[last] * length * s
    tip_vy = ovy[last] + omegas[last] * length * c
    rel_x, rel_y = tip_vx - yaw_rate * tip_y - flow_x, tip_vy + yaw_rate * tip_x - flow_y
    thrust, lateral = _edge_force(rel_x, rel_y, gammas[last], flow_x, virtual_mass_kg_m, form, reading, lateral_force)
    link_fx[last] -= thrust
    link_fy[last] += lateral
    link_mz[last] += tip_y * thrust + tip_x * lateral
    fx = fy = mz = 0.0
    for j in range(last, -1, -1):
        fx += link_fx[j]
        fy += link_fy[j]
        mz += link_mz[j]
        out[j] = mz - (ox[j] * fy - oy[j] * fx)
    out[n] = thrust
    out[n + 1] = tip_x
    out[n + 2] = tip_y
    out[n + 3] = tip_vx
    out[n + 4] = tip_vy
    end = drag_start + 3 * p_count
    out[end] = power_sum
    out[end + 1] = fx
    out[end + 2] = fy
    out[end + 3] = mz


@njit
def _swim_state(body, nb, velocity_scale, body_previous):
    """s = (x, y, ψ, u, v, r) of ``base_swim_state``, the base's v extrapolated by
    ``velocity_scale`` from ``body_previous`` (0: as it is)."""
    s = np.zeros(6)
    if nb == 1:
        s[0] = body[0]
        s[3] = body[1] + velocity_scale * (body[1] - body_previous[1])
        return s
    xd = body[3] + velocity_scale * (body[3] - body_previous[3])
    yd = body[4] + velocity_scale * (body[4] - body_previous[4])
    r = body[5] + velocity_scale * (body[5] - body_previous[5])
    c, sn = math.cos(body[2]), math.sin(body[2])
    s[0], s[1], s[2] = body[0], body[1], body[2]
    s[3] = c * xd + sn * yd
    s[4] = c * yd - sn * xd
    s[5] = r
    return s


@njit
def swimming_loads_into(out, link_lengths, x, x_previous, extrapolation, body, body_previous, body_extrapolation,
                        has_previous, nb, panels, virtual_mass_kg_m, form, reading, rho, apply_drag, swim, time_step_s,
                        surge_lighthill, lateral_force):
    """``SwimmingTailHydrodynamics``' loads vector: ``tail_loads_into`` in the body's flow,
    then the base joint's generalized force (nb) and the swim state (6). ``body`` and
    ``body_previous``: the base joint's (q, v) now and one step earlier (``has_previous``
    false: ``body`` itself), the base's v extrapolated by ``body_extrapolation`` as the
    joints' is by ``extrapolation``; ``swim`` = (x_g, ½ρC_D S_A, ΔY = Y_am − X_am, Y_v, Y_vv,
    N_r, N_rr) (``SwimParams``)."""
    s = _swim_state(body, nb, body_extrapolation if has_previous else 0.0, body_previous)
    x_g = swim[0]
    tail_loads_into(out, link_lengths, x, x_previous, extrapolation, s[3], s[4] - x_g * s[5], s[5], panels,
                    virtual_mass_kg_m, form, reading, rho, apply_drag, lateral_force)
    n = link_lengths.shape[0]
    net = n + 5 + 3 * panels.shape[0] + 1
    sway_rate = 0.0
    if nb == 3 and has_previous:
        sway_rate = (_swim_state(body, nb, 0.0, body_previous)[4]
                     - _swim_state(body_previous, nb, 0.0, body_previous)[4]) / time_step_s
    fx_rig = -out[n] if surge_lighthill else out[net]
    fy_rig, mz = out[net + 1], out[net + 2]
    u, v, r = s[3], s[4], s[5]
    excess = swim[2]
    sway_damping = -(swim[3] + swim[4] * abs(v)) * v
    yaw_damping = -(swim[5] + swim[6] * abs(r)) * r
    body_x = -excess * v * r - swim[1] * u * abs(u)
    body_y = excess * sway_rate + sway_damping
    body_z = excess * u * v + yaw_damping
    c, sn = math.cos(s[2]), math.sin(s[2])
    fx, fy = -(c * fx_rig - sn * fy_rig), -(sn * fx_rig + c * fy_rig)
    dx, dy = -x_g * c, -x_g * sn
    base = net + 3
    out[base] = fx + c * body_x - sn * body_y
    if nb == 3:
        out[base + 1] = fy + sn * body_x + c * body_y
        out[base + 2] = mz + dx * fy - dy * fx + body_z
    for i in range(6):
        out[base + nb + i] = s[i]


@njit
def surge_on_hold_rk3(times_s, thrust_n, x0, u0, surge_mass, drag_factor, out):
    """The surge-only swim dynamics, ẋ = u, (m_b − X_am)·u̇ = F_cx − ½ρC_D S_A·u|u|, fed a
    first-order hold through the thrust samples and integrated by Kutta's third-order
    Runge–Kutta (Drake's ``RungeKutta3Integrator``: c = 0, ½, 1; b = ⅙, ⅔, ⅙), one step per
    sample interval, so each step sees one linear piece of the hold. Writes (x, u) at every
    sample time into ``out`` (K, 2). ``swim_dynamics.simulate_swim``'s tethered case: with
    no lateral force or moment and v = r = ψ = 0 at the start, eq. (22)–(24) stay surge only."""
    x, u = x0, u0
    out[0, 0], out[0, 1] = x, u
    for k in range(times_s.size - 1):
        h = times_s[k + 1] - times_s[k]
        f0, f1 = thrust_n[k], thrust_n[k + 1]
        k1u = (f0 - drag_factor * u * abs(u)) / surge_mass
        k1x = u
        u2 = u + 0.5 * h * k1u
        k2u = (0.5 * (f0 + f1) - drag_factor * u2 * abs(u2)) / surge_mass
        k2x = u2
        u3 = u - h * k1u + 2.0 * h * k2u
        k3u = (f1 - drag_factor * u3 * abs(u3)) / surge_mass
        k3x = u3
        x += h * (k1x + 4.0 * k2x + k3x) / 6.0
        u += h * (k1u + 4.0 * k2u + k3u) / 6.0
        out[k + 1, 0], out[k + 1, 1] = x, u


# The systems' hot path in a diagram: one ``StepHistory`` output y holds the states (and
# their previous steps) at the starts ``at``; the constants come first so that the systems
# bind them once (``functools.partial``) and a step passes only what changes.

@njit
def tail_loads_from_history(link_lengths, at, extrapolation, panels, form, reading, rho, apply_drag, lateral_force,
                            out, y, virtual_mass_kg_m, flow_x, flow_y, yaw_rate):
    """``tail_loads_into`` with x and x_previous read from ``y`` at ``at`` = (x, x_previous)."""
    m = 2 * link_lengths.shape[0]
    tail_loads_into(out, link_lengths, y[at[0]:at[0] + m], y[at[1]:at[1] + m], extrapolation, flow_x, flow_y,
                    yaw_rate, panels, virtual_mass_kg_m, form, reading, rho, apply_drag, lateral_force)


@njit
def swimming_loads_from_history(link_lengths, at, extrapolation, nb, panels, form, reading, rho, apply_drag, swim,
                                time_step_s, surge_lighthill, lateral_force, out, y, virtual_mass_kg_m):
    """``swimming_loads_into`` (previous states present) with x, x_previous, body and
    body_previous read from ``y`` at ``at`` = their four starts."""
    m, mb = 2 * link_lengths.shape[0], 2 * nb
    swimming_loads_into(out, link_lengths, y[at[0]:at[0] + m], y[at[1]:at[1] + m], extrapolation,
                        y[at[2]:at[2] + mb], y[at[3]:at[3] + mb], extrapolation, True, nb, panels, virtual_mass_kg_m,
                        form, reading, rho, apply_drag, swim, time_step_s, surge_lighthill, lateral_force)
