"""Inverse dynamics of the pinned planar tail in water, in closed form and with exact
derivatives: the link study's torque model (thesis §3.2, eq. 19–21).

The tail is a serial chain of N links turning about z from a welded base at the origin,
as ``study.TailLoads`` builds it in a ``MultibodyPlant`` (zero gravity, zero joint
damping: the torque is the load the servo must deliver). Per link i (0-based) with
heading γ_i = Σ_{j≤i} q_j, rate ω_i = Σ v_j, angular acceleration α_i = Σ v̇_j, unit
axis e_i = (cos γ_i, sin γ_i) and normal n_i = (−sin γ_i, cos γ_i), the joints sit at

    o_0 = 0,   o_{i+1} = o_i + L_i e_i,
    ȯ_{i+1} = ȯ_i + L_i ω_i n_i,   ö_{i+1} = ö_i + L_i (α_i n_i − ω_i² e_i).

Link i has mass m_i, first moment s_i = m_i x_cm,i along its axis and inertia I_O,i about
its joint (the parts of ``TailDesign.link_mass_parts``: the shell, the next servo, the
fin; the shell's mass is shared in proportion to length). Its inertial force and
moment about o_i are

    F_i = m_i ö_i + s_i (α_i n_i − ω_i² e_i),   M_i = I_O,i α_i + s_i (e_i × ö_i),

and the joint torques of the inverse dynamics are (z components of planar crosses)

    τ_j = Σ_{i≥j} [M_i − M_i^ext + (o_i − o_j) × (F_i − F_i^ext)] − T (y_tip − y_j),

with F^ext, M^ext the drag of each link's panels (eq. 19 by strip theory, the closed form
of ``hydrodynamics.planar_panel_drag``, here on arrays) and T = (m/2) ẏ_tip² Lighthill's
thrust at the tip (eq. 20 at U = 0, the tethered rig), acting along −x.

Every function takes numpy arrays or ``Dual`` numbers (forward-mode derivatives carried
as an extra trailing axis), so the link study gets values and exact Jacobians from one
evaluation; ``tests/test_planar_dynamics.py`` checks the torques against
``MultibodyPlant.CalcInverseDynamics`` and the derivatives against finite differences.
"""

from dataclasses import dataclass

import numpy as np

from fishdrake import servo


class Dual:
    """A value array (shape S) with its derivatives (shape S + (M,)) in M directions.

    Arithmetic with plain numbers and arrays broadcasts over S; ``abs`` differentiates
    with sign(value) (the study uses it only where the value does not cross zero or the
    function is C¹ there)."""

    __array_ufunc__ = None  # numpy arrays defer to Dual's reflected operators

    def __init__(self, value, deriv):
        self.value = np.asarray(value, dtype=float)
        self.deriv = np.asarray(deriv, dtype=float)

    @classmethod
    def seed(cls, values, offset, size):
        """Independent variables: ``values`` (k,) as directions offset … offset + k − 1 of ``size``."""
        values = np.atleast_1d(np.asarray(values, dtype=float))
        deriv = np.zeros(values.shape + (size,))
        deriv[np.arange(values.size), offset + np.arange(values.size)] = 1.0
        return cls(values, deriv)

    @staticmethod
    def _parts(other):
        if isinstance(other, Dual):
            return other.value, other.deriv
        return np.asarray(other, dtype=float), None

    def __add__(self, other):
        v, d = self._parts(other)
        return Dual(self.value + v, self.deriv if d is None else self.deriv + d)

    __radd__ = __add__

    def __neg__(self):
        return Dual(-self.value, -self.deriv)

    def __sub__(self, other):
        v, d = self._parts(other)
        return Dual(self.value - v, self.deriv if d is None else self.deriv - d)

    def __rsub__(self, other):
        return (-self) + other

    def __mul__(self, other):
        v, d = self._parts(other)
        deriv = self.deriv * v[..., None]
        if d is not None:
            deriv = deriv + self.value[..., None] * d
        return Dual(self.value * v, deriv)

    __rmul__ = __mul__

    def __truediv__(self, other):
        v, d = self._parts(other)
        deriv = self.deriv / v[..., None]
        if d is not None:
            deriv = deriv - (self.value / v**2)[..., None] * d
        return Dual(self.value / v, deriv)

    def __rtruediv__(self, other):
        v = np.asarray(other, dtype=float)
        return Dual(v / self.value, -(v / self.value**2)[..., None] * self.deriv)

    def __pow__(self, power):
        if int(power) != power:
            raise ValueError(f"Dual ** {power!r}: only integer powers")
        return Dual(self.value**power, (power * self.value ** (power - 1))[..., None] * self.deriv)

    def __abs__(self):
        return self * np.sign(self.value)

    def __getitem__(self, index):
        return Dual(self.value[index], self.deriv[index])

    @property
    def shape(self):
        return self.value.shape


def value_of(x):
    """The value of a ``Dual`` without its derivatives, or the array itself."""
    return x.value if isinstance(x, Dual) else np.asarray(x, dtype=float)


def sin(x):
    """sin of a number, array or ``Dual`` (with its derivatives)."""
    if isinstance(x, Dual):
        return Dual(np.sin(x.value), np.cos(x.value)[..., None] * x.deriv)
    return np.sin(x)


def cos(x):
    """cos of a number, array or ``Dual`` (with its derivatives)."""
    if isinstance(x, Dual):
        return Dual(np.cos(x.value), -np.sin(x.value)[..., None] * x.deriv)
    return np.cos(x)


def where(condition, a, b):
    """Elementwise a where ``condition`` (a plain bool array), else b."""
    condition = np.asarray(condition, dtype=bool)
    if not isinstance(a, Dual) and not isinstance(b, Dual):
        return np.where(condition, a, b)
    va, da = Dual._parts(a)
    vb, db = Dual._parts(b)
    size = (da if da is not None else db).shape[-1]
    shape = np.broadcast_shapes(condition.shape, va.shape, vb.shape)
    da = np.zeros(shape + (size,)) if da is None else da
    db = np.zeros(shape + (size,)) if db is None else db
    return Dual(np.where(condition, va, vb), np.where(condition[..., None], da, db))


def cumsum(x, axis=-1):
    """Cumulative sum along the value axis ``axis`` (negative: counted on the value's axes)."""
    if isinstance(x, Dual):
        axis = axis % x.value.ndim
        return Dual(np.cumsum(x.value, axis=axis), np.cumsum(x.deriv, axis=axis))
    return np.cumsum(x, axis=axis)


def reverse_cumsum(x, axis=-1):
    """Σ_{i ≥ j} x_i along ``axis``."""
    if isinstance(x, Dual):
        axis = axis % x.value.ndim
        return Dual(np.flip(np.cumsum(np.flip(x.value, axis), axis), axis),
                    np.flip(np.cumsum(np.flip(x.deriv, axis), axis), axis))
    return np.flip(np.cumsum(np.flip(x, axis), axis), axis)


def mean(x, axis=0):
    """The mean over ``axis`` of an array or ``Dual`` (with its derivatives)."""
    if isinstance(x, Dual):
        axis = axis % x.value.ndim
        return Dual(np.mean(x.value, axis=axis), np.mean(x.deriv, axis=axis))
    return np.mean(x, axis=axis)


def stack(items, axis=-1):
    """Stacks duals (or arrays) of equal value shape along a new value axis."""
    if not any(isinstance(i, Dual) for i in items):
        return np.stack(items, axis=axis)
    size = next(i.deriv.shape[-1] for i in items if isinstance(i, Dual))
    shape = np.broadcast_shapes(*(value_of(i).shape for i in items))
    values, derivs = [], []
    for item in items:
        v, d = Dual._parts(item)
        values.append(np.broadcast_to(v, shape))
        derivs.append(np.zeros(shape + (size,)) if d is None else np.broadcast_to(d, shape + (size,)))
    axis_v = axis % (len(shape) + 1)
    return Dual(np.stack(values, axis=axis_v), np.stack(derivs, axis=axis_v))


def total(x, axis=-1):
    """Σ along the value axis ``axis`` (one reduction, not a Python sum of slices)."""
    if isinstance(x, Dual):
        axis = axis % x.value.ndim
        return Dual(np.sum(x.value, axis=axis), np.sum(x.deriv, axis=axis))
    return np.sum(x, axis=axis)


def columns(x, n):
    """(K, n) copies of x (K,) side by side (a broadcast view, array or Dual)."""
    if isinstance(x, Dual):
        return Dual(np.broadcast_to(x.value[:, None], x.value.shape + (n,)),
                    np.broadcast_to(x.deriv[:, None], x.value.shape + (n,) + x.deriv.shape[1:]))
    return np.broadcast_to(np.asarray(x, dtype=float)[:, None], np.shape(x) + (n,))


def plus_last(x, y):
    """x (K, N) with y (K,) added to its last column (arrays or Duals)."""
    if not isinstance(x, Dual) and not isinstance(y, Dual):
        return np.concatenate([x[:, :-1], (x[:, -1] + y)[:, None]], axis=1)
    last = x[:, -1] + y
    x = x if isinstance(x, Dual) else Dual(x, np.zeros(np.shape(x) + last.deriv.shape[-1:]))
    return Dual(np.concatenate([x.value[:, :-1], last.value[:, None]], axis=1),
                np.concatenate([x.deriv[:, :-1], last.deriv[:, None]], axis=1))


def cross(ax, ay, bx, by):
    """z component of (a_x, a_y, 0) × (b_x, b_y, 0)."""
    return ax * by - ay * bx


# ----------------------------------------------------------------------------- parameters


@dataclass(frozen=True)
class PlanarTailParams:
    """The constants of the planar tail: ``TailDesign``'s masses and geometry, the
    ``HydroConfig`` drag coefficients and the virtual mass (see ``from_design``)."""

    total_mass_kg: float
    servo_mass_kg: float
    servo_izz_kg_m2: float  # the riding servo's box about its own centre
    fin_mass_kg: float
    fin_izz_kg_m2: float  # the fin plate about its own centre
    fin_chord_m: float
    fin_width_m: float
    link_width_m: float
    link_height_m: float
    link_normal_cd: float
    link_axial_cd: float
    fin_normal_cd: float
    fin_axial_cd: float
    water_density_kg_m3: float
    virtual_mass_kg_m: float
    enable_drag: bool = True
    lateral_reactive_force: bool = True  # the reactive force's lateral part at the tip (HydroConfig's)
    thrust_form: str = "thesis"  # HydroConfig.thrust_form: eq. (20)'s form at U > 0 (``tip_reactive_force``)

    @classmethod
    def from_design(cls, design, hydro, virtual_mass_kg_m):
        """From a ``tail_model.TailDesign`` (its lengths are ignored: they are the variables),
        a ``scenario.HydroConfig`` and m [kg/m] (0 with the thrust off)."""
        servo_box = np.array([servo.SERVO_LENGTH_M, 0.034])  # as TailDesign.link_mass_parts
        return cls(
            total_mass_kg=design.total_mass_kg, servo_mass_kg=design.servo_mass_kg,
            servo_izz_kg_m2=design.servo_mass_kg * float(servo_box @ servo_box) / 12.0,
            fin_mass_kg=design.fin_mass_kg,
            fin_izz_kg_m2=design.fin_mass_kg * (design.fin_chord_m**2 + design.fin_thickness_m**2) / 12.0,
            fin_chord_m=design.fin_chord_m, fin_width_m=design.fin_width_m, link_width_m=design.link_width_m,
            link_height_m=design.link_height_m, link_normal_cd=hydro.link_normal_cd,
            link_axial_cd=hydro.link_axial_cd, fin_normal_cd=hydro.fin_normal_cd, fin_axial_cd=hydro.fin_axial_cd,
            water_density_kg_m3=hydro.water_density_kg_m3,
            virtual_mass_kg_m=float(virtual_mass_kg_m) if hydro.enable_thrust else 0.0,
            enable_drag=bool(hydro.enable_drag), lateral_reactive_force=bool(hydro.lateral_reactive_force),
            thrust_form=str(hydro.thrust_form))


def link_mass_properties(lengths, params):
    """(m_i, s_i = m_i x_cm,i, I_O,i) per link: (N,) each [kg, kg·m, kg·m²], for lengths (N,)
    (an array or a Dual): the shell box (share L_i / ΣL of the shell mass, centred at L_i/2),
    the next joint's servo at L_i (all links but the last) and the fin at L_N − c/2."""
    n = value_of(lengths).size
    total = lengths[0] if n == 1 else sum(lengths[i] for i in range(n))
    shell_total = params.total_mass_kg - n * params.servo_mass_kg - params.fin_mass_kg
    shell = lengths * (shell_total / total) if not isinstance(total, Dual) else (lengths * shell_total) / total
    last = np.arange(n) == n - 1
    w2 = params.link_width_m**2
    servo_m = np.where(last, 0.0, params.servo_mass_kg)
    fin_m = np.where(last, params.fin_mass_kg, 0.0)
    fin_x = lengths - params.fin_chord_m / 2
    mass = shell + (servo_m + fin_m)
    first = shell * lengths * 0.5 + lengths * servo_m + fin_x * fin_m
    inertia = (shell * (lengths**2 * (1.0 / 12.0) + w2 / 12.0) + shell * lengths**2 * 0.25
               + np.where(last, 0.0, params.servo_izz_kg_m2) + lengths**2 * servo_m
               + np.where(last, params.fin_izz_kg_m2, 0.0) + fin_x**2 * fin_m)
    return mass, first, inertia


# ----------------------------------------------------------------------------- drag


def _signed_square_integrals(a, b, start, cut, end, sign_1, sign_2):
    """∫ u² ds and ∫ s·u² ds for u = a + b·s (``hydrodynamics._poly_integrals`` without the
    cube the torque model does not need) over [start, cut] times sign_1 plus over [cut, end]
    times sign_2, in one pass: both are linear in the powers of the ends, so each power
    enters once, as sign_2 end^j − sign_1 start^j + (sign_1 − sign_2) cut^j."""
    change = sign_1 - sign_2
    d1 = end * sign_2 - start * sign_1 + cut * change
    cut2, end2, start2 = cut * cut, end * end, start * start
    d2 = end2 * sign_2 - start2 * sign_1 + cut2 * change
    d3 = (end2 * end) * sign_2 - (start2 * start) * sign_1 + (cut2 * cut) * change
    d4 = (end2 * end2) * sign_2 - (start2 * start2) * sign_1 + (cut2 * cut2) * change
    a2, ab, b2 = a * a, a * b, b * b
    return a2 * d1 + ab * d2 + b2 * d3 * (1.0 / 3.0), a2 * d2 * 0.5 + ab * d3 * (2.0 / 3.0) + b2 * d4 * 0.25


def panel_drag(vx, vy, omega, c, s, start, end, normal_area_per_length, axial_area, normal_cd, axial_cd, rho):
    """``hydrodynamics.planar_panel_drag`` on arrays (and Duals): eq. (19) integrated exactly
    along a straight panel from s = start to end on a body whose origin moves at (vx, vy)
    [m/s], turning at ω [rad/s], heading (c, s) = (cos γ, sin γ). The span splits where the
    normal velocity u(s) = a + ω s vanishes (clipped into the span: a piece of zero length
    contributes nothing, and since u = 0 at the cut its motion does not change the
    integrals to first order). Returns (f_x, f_y, τ_z about the body origin) in W."""
    v_axial = vx * c + vy * s
    a = vy * c - vx * s
    omega_v = value_of(omega)
    tiny = np.abs(omega_v) < 1e-300
    safe_omega = where(tiny, 1.0, omega)
    root = where(tiny, value_of(start) * np.ones_like(omega_v), -a / safe_omega)
    root_v = value_of(root)
    cut = where(root_v < value_of(start), start * np.ones_like(root_v), where(root_v > value_of(end), end * np.ones_like(root_v), root))
    signs = [np.where(value_of(a) + omega_v * (0.5 * (value_of(p) + value_of(q))) >= 0.0, 1.0, -1.0)
             for p, q in ((start, cut), (cut, end))]
    int_u2, int_su2 = _signed_square_integrals(a, omega, start, cut, end, *signs)
    kn = 0.5 * rho * normal_cd * normal_area_per_length
    f_normal = int_u2 * (-kn)
    torque = int_su2 * (-kn)
    f_axial = abs(v_axial) * v_axial * (axial_area * (-0.5 * rho * axial_cd))
    return f_axial * c - f_normal * s, f_axial * s + f_normal * c, torque


# ----------------------------------------------------------------------------- the chain


def _per_link(x, k):
    """(K, N) from a (N,) per-link quantity (array or Dual)."""
    if isinstance(x, Dual):
        return Dual(np.broadcast_to(x.value, (k,) + x.value.shape),
                    np.broadcast_to(x.deriv, (k,) + x.deriv.shape))
    return np.broadcast_to(np.asarray(x, dtype=float), (k,) + np.shape(x))


@dataclass
class ChainLoads:
    """One evaluation of ``chain_inverse_dynamics`` along K samples (arrays or Duals)."""

    tau: object  # (K, N) joint torques [N·m]
    tip_lateral_velocity: object  # (K,) ẏ_tip [m/s]
    thrust: object  # (K,) Lighthill's T [N]
    drag_x: object  # (K,) x component of the panels' drag on the whole tail [N]
    tip_slope_angle: object  # (K,) γ_N [rad]
    rig_thrust: object = None  # (K,) the load cell's forward force on the rig: dP_x/dt + T − drag_x [N]


def tip_reactive_force(tip_vx, tip_vy, c, s, flow_x, params):
    """(T [N] along the swimming direction −x, F_y [N]) of the reactive force at the tip, as
    ``hydrodynamics.trailing_edge_force`` (the material reading of ∂h/∂t) computes it, on
    arrays or Duals: the tip moving at (ẋ, ẏ) in the rig, its link at heading (cos γ, sin γ),
    the water streaming past the rig at U = ``flow_x`` along +x (head to tail; 0 on the
    tethered rig). The tip's velocity through the water is (ẋ − U, ẏ), its normal part
    w = ẏ cos γ − (ẋ − U) sin γ and its tangential part u = (ẋ − U) cos γ + ẏ sin γ.
    ``params.thrust_form`` (``hydrodynamics.THRUST_FORMS``): "thesis", eq. (20)'s integrand
    T = (m/2)(ẏ² − U² tan² γ); "full_w", w' = ẏ + U tan γ in place of ẏ; "large_amplitude",
    Lighthill's T = m(w ẏ − ½ w² cos γ). At U = 0 the first two are (m/2) ẏ². F_y is
    Lighthill's large-amplitude lateral part m(w u cos γ − ½ w² sin γ) for every form (0
    without ``params.lateral_reactive_force``)."""
    m = params.virtual_mass_kg_m
    rel_x = tip_vx - flow_x
    w = tip_vy * c - rel_x * s
    form = params.thrust_form
    if form == "large_amplitude":
        thrust = (w * tip_vy - (w * w) * c * 0.5) * m
    elif form in ("thesis", "full_w"):
        if isinstance(flow_x, Dual) or value_of(flow_x).any():
            slope = s / where(value_of(c) > 1e-3, c, 1e-3)  # tan γ, as trailing_edge_thrust clamps it
            lateral = tip_vy if form == "thesis" else tip_vy + flow_x * slope
            thrust = (lateral * lateral - (flow_x * flow_x) * (slope * slope)) * (0.5 * m)
        else:
            thrust = tip_vy * tip_vy * (0.5 * m)
    else:
        raise ValueError(f"thrust_form = {form!r}: the study models 'thesis', 'full_w' and 'large_amplitude'")
    if not (params.lateral_reactive_force and m):
        return thrust, None
    u = rel_x * c + tip_vy * s
    return thrust, (w * u * c - (w * w) * s * 0.5) * m


def chain_inverse_dynamics(lengths, q, v, vdot, params, flow_x=0.0):
    """The joint torques that make the pinned tail follow (q, v, v̇) (K, N) under drag and the
    tip's reactive force (see the module docstring), with the tip's lateral velocity, the
    thrust and the drag's x component. ``lengths`` (N,), q, v, v̇ (K, N): arrays or Duals.
    ``flow_x`` U [m/s] (a number or a Dual scalar): the water streaming past the rig along +x
    (head to tail), as past the tail of a body swimming at U (``swim_dynamics.rig_flow`` with
    sway and yaw off); 0, the default, is the tethered rig in still water. The panels' drag
    and the reactive force see each point's velocity through the water (``tip_reactive_force``)."""
    k = value_of(q).shape[0]
    n = value_of(lengths).size
    gamma, omega, alpha = cumsum(q, 1), cumsum(v, 1), cumsum(vdot, 1)
    c, s = cos(gamma), sin(gamma)
    lk = _per_link(lengths, k)
    step_x, step_y = lk * c, lk * s

    def shifted(x):  # joint positions o_i = Σ_{m<i} step_m (the exclusive prefix sum), and the tip's
        total = cumsum(x, 1)
        return total - x, total[:, n - 1]

    ox, tip_x = shifted(step_x)
    oy, tip_y = shifted(step_y)
    vel_x, vel_y = -(lk * omega) * s, (lk * omega) * c
    vox, tip_vx = shifted(vel_x)
    voy, tip_vy = shifted(vel_y)
    acc_x = -(lk * alpha) * s - (lk * omega**2) * c
    acc_y = (lk * alpha) * c - (lk * omega**2) * s
    aox, _ = shifted(acc_x)
    aoy, _ = shifted(acc_y)

    mass, first, inertia = (_per_link(x, k) for x in link_mass_properties(lengths, params))
    fx = mass * aox + first * (-(alpha * s) - omega**2 * c)
    fy = mass * aoy + first * (alpha * c - omega**2 * s)
    moment = inertia * alpha + first * cross(c, s, aox, aoy)

    rho = params.water_density_kg_m3
    drag_x = 0.0
    if params.enable_drag:
        chord = params.fin_chord_m
        shell_end = lk - np.where(np.arange(n) == n - 1, chord, 0.0)
        height_plus_width = params.link_height_m + params.link_width_m
        rel_x = vox - flow_x  # each link's origin through the water
        dx, dy, dm = panel_drag(rel_x, voy, omega, c, s, np.zeros((k, n)), shell_end, params.link_height_m,
                                shell_end * (2 * height_plus_width), params.link_normal_cd, params.link_axial_cd,
                                rho)
        last = n - 1
        lx, ly, lm = panel_drag(rel_x[:, last], voy[:, last], omega[:, last], c[:, last], s[:, last],
                                shell_end[:, last], lk[:, last], params.fin_width_m,
                                2 * chord * params.fin_width_m, params.fin_normal_cd, params.fin_axial_cd, rho)
        dx, dy, dm = plus_last(dx, lx), plus_last(dy, ly), plus_last(dm, lm)
        fx, fy, moment = fx - dx, fy - dy, moment - dm
        drag_x = total(dx, 1)
    cn, sn = c[:, n - 1], s[:, n - 1]
    thrust, lateral = tip_reactive_force(tip_vx, tip_vy, cn, sn, flow_x, params)
    # The weld's reaction R = dP/dt − F (as the rig's load cell): Σ F_i − drag along x, plus T.
    rig_thrust = total(fx, 1) + thrust
    # Σ_{i≥j} (o_i − o_j) × F_i = Σ_{i≥j} o_i × F_i − o_j × Σ_{i≥j} F_i
    net_x, net_y = reverse_cumsum(fx, 1), reverse_cumsum(fy, 1)
    tau = (reverse_cumsum(moment + cross(ox, oy, fx, fy), 1) - cross(ox, oy, net_x, net_y)
           - columns(thrust, n) * (columns(tip_y, n) - oy))
    if lateral is not None:  # the reactive force's lateral part at the tip (hydrodynamics.reactive_lateral_force)
        tau = tau - columns(lateral, n) * (columns(tip_x, n) - ox)
    return ChainLoads(tau, tip_vy, thrust, drag_x, gamma[:, n - 1], rig_thrust)


# ----------------------------------------------------------------------------- harmonic drives


def harmonic_motion(amplitudes, phases, frequency_hz, phases_of_samples):
    """θ, θ̇, θ̈ (K, N) of θ_i = A_i sin(ψ_k + φ_i) at the drive phases ψ_k = 2π f t_k (K,),
    with A, φ (N,) and f (scalar) arrays or Duals."""
    psi = np.asarray(phases_of_samples, dtype=float)[:, None]
    k = psi.shape[0]
    arg = _per_link(phases, k) + psi
    amp = _per_link(amplitudes, k)
    if isinstance(frequency_hz, Dual):
        frequency_hz = Dual(frequency_hz.value.reshape(()), frequency_hz.deriv.reshape(frequency_hz.deriv.shape[-1:]))
    w = frequency_hz * (2 * np.pi)
    theta = amp * sin(arg)
    return theta, amp * cos(arg) * w, -(theta * (w * w))
