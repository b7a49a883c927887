"""The servo's position controller as a Drake system (thesis §3.2.1, Table 3.3).

``ServoPid`` runs the Dynamixel law of ``fishdrake.servo`` in the servo's own units, so
the gains in a scenario are the numbers written to the real control table.
"""

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.systems.framework import LeafSystem, ValueProducer
from pydrake.systems.primitives import MatrixGain

from fishdrake import servo
from fishdrake.servo import GOAL_RATE_RULES, SERVO_PD_FORMULATIONS, SERVO_SCHEMES  # noqa: F401
from fishdrake.step_history import AddStepHistory


class ServoPid(LeafSystem):
    """Dynamixel XM430 position PID with PWM clamp and torque–speed line.

    .. pydrake_system::

        name: ServoPid
        input_ports:
        - estimated_state
        - desired_state
        output_ports:
        - control
        - pwm
        - current

    Per joint, with e = θ_d − θ in pulses (4096 per turn) and ė in pulses per
    ``params.derivative_time_unit_s``::

        PWM = clamp(P/128·e + I/65536·∫e + D/16·ė, ±885),  duty = PWM/885,
        τ_motor = τ_stall·(duty − ω/ω_no_load).

    ``control`` [N·m] is the duty part τ_stall·duty. The −τ_stall·ω/ω_no_load part is
    the tail model's joint damping (``TailDesign.joint_damping_nm_s``), which Drake's
    discrete solver integrates implicitly — the motor's back-EMF is far stiffer than an
    explicit 1 ms step could carry on the light caudal link. ``current`` [A] is the
    winding's current, (τ + b·ω)/K_t with the standby draw (``servo.motor_current``); ``pwm`` the clamped command.
    ``estimated_state`` and ``desired_state`` are (θ, θ̇) of the N joints [rad, rad/s].
    The integral ∫e is a discrete state A advanced every ``integral_period_s`` = h by the
    error at the tick, A[k+1] = A[k] + h·e[k], and read as A[k] + h/2·e[k] (its start set
    to −h/2·e[0] at initialization): the trapezoidal rule over the ticks, ∫₀^t_k e dt to
    O(h²), the same instant t_k as the trapezoidal PD (``integral_rule`` "rectangle", the
    running sum A[k] alone, lags by h/2 and is first order; kept for comparison).
    ``update_sees_next_state``: the tick's update reads the plant's state after the plant's
    own update at the same tick (a discrete plant with sampled output ports, as the station
    builds it), so e[k] is formed with q[k] = q[k+1] − h·v[k+1]; without it an update that
    read q[k+1] as q[k] left the term first order (−1.04 % on the trevally's mean at I 1000).

    ``pd_in_plant=True`` splits the same law between this system and the plant: the P
    and D terms become the gains of the plant's PD-controlled actuators
    (``plant_pd_gains``: the servo gains in SI, applied by Drake's discrete solver
    implicitly at the next step, clamped at the stall torque = the ±885 PWM clamp), and
    ``control`` carries only the I term as feed-forward. ``pwm`` and ``current`` still
    report the whole law. Implicit, the stiff caudal servo (70 N·m/rad on a 4.5e-4 kg·m²
    link) stays stable at 5 ms steps, where the explicit law needs ≤ 2 ms.
    """

    def __init__(self, gains, params=None, integral_period_s=1e-3, pd_in_plant=False, integral_rule="trapezoidal",
                 update_sees_next_state=False):
        super().__init__()
        # A discrete MultibodyPlant with sampled output ports (MultibodyPlantConfig's default, the
        # station's plant) hands the discrete updates of other systems at t_k its state after its
        # own update, x[k+1]; the error of the tick is then g_k − (q[k+1] − h·v[k+1]) (the plant
        # moves q by h·v[k+1]). tests/test_servo_pd.py holds Drake to that ordering.
        self.update_sees_next_state = bool(update_sees_next_state)
        if integral_rule not in INTEGRAL_RULES:
            raise ValueError(f"integral rule {integral_rule!r} is not allowed; choose one of {', '.join(INTEGRAL_RULES)}")
        self.integral_rule = integral_rule
        self.pd_in_plant = bool(pd_in_plant)
        self.gains = tuple(gains)
        self.params = servo.ServoParams() if params is None else params
        n = len(self.gains)
        self._n = n
        kp, ki, kd = servo._gain_arrays(self.gains)
        # PWM per radian (per rad/s, per rad·s): the servo's unit conversions folded in once.
        self._kp_rad = kp / servo.RAD_PER_PULSE
        self._kd_rad = kd / servo.RAD_PER_PULSE * self.params.derivative_time_unit_s
        self._ki_rad = ki / servo.RAD_PER_PULSE / self.params.integral_time_unit_s
        self._any_integral = bool(np.any(ki != 0))
        self._pwm_limit = float(self.params.pwm_limit)
        self._estimated = self.DeclareVectorInputPort("estimated_state", 2 * n)
        self._desired = self.DeclareVectorInputPort("desired_state", 2 * n)
        self._integral = self.DeclareDiscreteState(n)
        if np.any(ki != 0):
            self.DeclarePeriodicDiscreteUpdateEvent(integral_period_s, 0.0, self._update_integral)
            if integral_rule == "trapezoidal":
                self.DeclareInitializationDiscreteUpdateEvent(self._start_integral)
        self._integral_period = integral_period_s
        self._pwm_cache = self.DeclareCacheEntry(
            "pwm", ValueProducer(allocate=lambda: AbstractValue.Make(np.zeros(n)), calc=self._calc_pwm_cache),
            prerequisites_of_calc={self.all_input_ports_ticket(), self.xd_ticket()})
        deps = {self._pwm_cache.ticket()}
        self.DeclareVectorOutputPort("control", n, self._calc_control, prerequisites_of_calc=deps)
        self.DeclareVectorOutputPort("pwm", n, self._calc_pwm, prerequisites_of_calc=deps)
        self.DeclareVectorOutputPort("current", n, self._calc_current,
                                     prerequisites_of_calc={self._pwm_cache.ticket(), self.all_input_ports_ticket()})

    def _errors(self, context):
        x = self._estimated.Eval(context)
        error = self._desired.Eval(context) - x
        n = self._n
        return error[:n], error[n:], x[n:]

    def _calc_pwm_cache(self, context, cache_value):
        # Same law as servo.pid_pwm (a test holds them equal), with the conversions precomputed.
        error = self._desired.Eval(context) - self._estimated.Eval(context)
        n = self._n
        pwm = self._kp_rad * error[:n] + self._kd_rad * error[n:]
        if self._any_integral:
            pwm += self._ki_rad * self._integral_value(context, error[:n])
        cache_value.set_value(np.clip(pwm, -self._pwm_limit, self._pwm_limit))

    def _integral_value(self, context, e):
        """∫e dt [rad·s] at the context's tick: A[k] + h/2·e[k] (trapezoidal) or A[k]."""
        integral = context.get_discrete_state(self._integral).get_value()
        return integral + 0.5 * self._integral_period * e if self.integral_rule == "trapezoidal" else integral

    def _start_integral(self, context, discrete_state):
        e, _, _ = self._errors(context)
        discrete_state.get_mutable_vector(self._integral).SetFromVector(-0.5 * self._integral_period * e)

    def _pwm(self, context):
        return self._pwm_cache.Eval(context)

    def _update_integral(self, context, discrete_state):
        e, _, omega = self._errors(context)
        if self.update_sees_next_state:  # e was read against q[k+1]: add back the step's h·v[k+1]
            e = e + self._integral_period * omega
        integral = context.get_discrete_state(self._integral).get_value() + e * self._integral_period
        discrete_state.get_mutable_vector(self._integral).SetFromVector(integral)

    def _calc_control(self, context, output):
        if self.pd_in_plant:  # only the I term; the plant applies P and D
            if self._any_integral:
                integral = self._integral_value(context, self._errors(context)[0])
                pwm = np.clip(self._ki_rad * integral, -self._pwm_limit, self._pwm_limit)
                output.SetFromVector(self.params.stall_torque_nm * pwm / servo.PWM_LIMIT)
            else:
                output.SetFromVector(np.zeros(self._n))
            return
        output.SetFromVector(self.params.stall_torque_nm * self._pwm(context) / servo.PWM_LIMIT)

    @property
    def has_integral(self):
        """Whether any joint has an I gain (the integral is then a discrete state)."""
        return self._any_integral

    def needs_control_port(self):
        """False when the plant runs P and D and there is no I term: ``control`` is then
        identically zero and the plant need not pull it each step."""
        return not self.pd_in_plant or self._any_integral

    def integral_torque_from_log(self, servo_goals, q):
        """The I term's torque [N·m] (K, N) that ``control`` feeds the plant at each tick
        of an every-step log of the servo's goals g_k and joint angles q[k] from t = 0 (in
        "pd_in_plant" form: the I part alone, PWM-clamped), the same rule as the loop's."""
        pwm = np.clip(self._ki_rad * self.integral_from_log(servo_goals, q), -self._pwm_limit, self._pwm_limit)
        return self.params.stall_torque_nm * pwm / servo.PWM_LIMIT

    def integral_from_log(self, servo_goals, q):
        """The servo's ∫e dt [rad·s] (K, N) as the loop reads it at each tick of an
        every-step log of goals g_k and joint angles q[k] from t = 0 (``integral_rule``)."""
        e = np.asarray(servo_goals, dtype=float) - np.asarray(q, dtype=float)
        h = self._integral_period
        running = h * np.vstack([np.zeros((1, self._n)), np.cumsum(e, axis=0)[:-1]])  # A[k] from A[0] = 0
        return running + 0.5 * h * (e - e[:1]) if self.integral_rule == "trapezoidal" else running

    def plant_pd_gains(self):
        """[(Kp [N·m/rad], Kd [N·m·s/rad])] per joint for the plant's PD actuators."""
        kp, _, kd = dynamixel_to_si_gains(self.gains, self.params)
        return list(zip(kp, kd))

    def _calc_pwm(self, context, output):
        output.SetFromVector(self._pwm(context))

    def _calc_current(self, context, output):
        _, _, omega = self._errors(context)
        torque = servo.motor_torque(self._pwm(context), omega, self.params)
        output.SetFromVector(servo.motor_current(torque, self.params, omega))


def dynamixel_to_si_gains(gains, params=None):
    """(kp [N·m/rad], ki [N·m/(rad·s)], kd [N·m·s/rad]) equivalent to Dynamixel gains in the
    unclamped range, for Drake's ``PidController`` option."""
    params = servo.ServoParams() if params is None else params
    kp, ki, kd = servo._gain_arrays(gains)
    torque_per_pwm = params.stall_torque_nm / servo.PWM_LIMIT
    per_rad = 1.0 / servo.RAD_PER_PULSE
    return (kp * per_rad * torque_per_pwm,
            ki * per_rad / params.integral_time_unit_s * torque_per_pwm,
            kd * per_rad * params.derivative_time_unit_s * torque_per_pwm)


# --- How the servo law meets Drake's discrete plant ---------------------------------
#
# The XM430 law, τ = clamp(K_p(θ_d − θ) + K_d(θ̇_d − θ̇) + K_i∫e, ±τ_stall) − c·θ̇ (the
# back-EMF c = τ_stall/ω_no-load acts beyond the PWM clamp), is what the simulated station
# must reproduce as its step h → 0 (tests/test_reference_chain.py holds it to a separately
# written continuous-time model). With ``ServoPid.pd_in_plant`` the P and D terms are the
# plant's PD actuators: Drake's SAP solver applies clamp(K_p(q_d − q[k+1]) + K_d'(v_d −
# v[k+1]), ±effort) implicitly, inside the effort clamp, with q[k+1] = q[k] + h·v[k+1]; the
# back-EMF is joint damping (implicit, on v[k+1]) plus, optionally, an explicit part.
#
# The plant's v[k+1] is the mean velocity of the step, the velocity at t_k+½, so the step's
# velocity change spans t_k−½ … t_k+½ and the law belongs at t_k. Scheme "trapezoidal"
# (the default; ``SERVO_SCHEMES``) feeds the solver
#     q_d = g(t_k) + h·v[k],   v_d = 2·ġ(t_k) − v[k],   K_d' = K_d/2,   joint damping c/2,
# and applies −(c/2)·v[k] beside the water's loads, which makes the clamped expression
#     K_p(g − q[k]) + K_d(ġ − ½(v[k] + v[k+1])) − K_p·h·(v[k+1] − v[k])
# — the law at t_k with the velocity averaged over the step (trapezoidal), less a damper on
# the step's velocity *change*, O(h²), that keeps the stiff caudal servo stable at any step
# (it acts as an added inertia K_p·h²). The back-EMF is c·½(v[k] + v[k+1]) outside the
# clamp. Everything that the clamp should see is inside it, the same at every step size,
# and the scheme is second order. Scheme "implicit" is plain backward Euler (goal for t_k+1,
# θ̇_d at t_k+1, K_d' = K_d, damping c implicit): first order, its K_p·h damper on the
# tracking error left in; kept for comparison. The explicit ``ServoPid`` (pd_in_plant
# false) evaluates the law at the step's start.
#
# The goal's rate θ̇_d is formed from the goal samples alone (a real servo receives only
# goal positions): "bdf2" (3g_k − 4g_k−1 + g_k−2)/(2h), the rate at g_k's own instant to
# O(h²); "backward" (g_k − g_k−1)/h, half a step earlier (first order).

# The choices above (``SERVO_SCHEMES``, ``GOAL_RATE_RULES``) and below (``SERVO_PD_FORMULATIONS``)
# are named in fishdrake.servo, below the systems, so the schema can check a scenario's choice
# without building one; ``INTEGRAL_RULES``: how ServoPid reads its ∫e (see its docstring).
INTEGRAL_RULES = ("trapezoidal", "rectangle")

# --- The same law without a constraint solve (``driver.servo_pd``) ------------------
#
# Below the effort clamp, the implicit PD law the solver applies is an explicit torque
# known at t_k plus a damper on the step's new velocity (q[k+1] = q[k] + h·v[k+1]):
#     K_p(q_d − q[k+1]) + K_d'(v_d − v[k+1]) = K_p(q_d − q[k]) + K_d'·v_d − (K_d' + h·K_p)·v[k+1].
# Drake's discrete plant treats joint damping implicitly, so formulation "damping" (the
# default) gives the joints the damping K_d' + h·K_p on top of the back-EMF's implicit
# share and feeds the rest, τ_ff = K_p(q_d − q[k]) + K_d'·v_d, through the actuation input
# (a C++ MatrixGain on the goal/state history): the same equations, with no constraint left
# for SAP to solve. It is exact only where the clamp is not reached, so the actuators' effort
# limit is lifted (Drake would clamp τ_ff alone) and every step's |τ| is checked from the
# run's every-step log (``servo_torque_from_log``); ``simulate.run`` redoes a run whose
# servo reached the clamp with "sap", the solver's clamped PD actuators.


def goal_lead_steps(pd_in_plant, scheme="trapezoidal"):
    """How many plant steps ahead the goal is read [steps]: the "implicit" scheme holds
    q[k+1] (one step on) to its goal; the trapezoidal and explicit forms apply the law at
    t_k."""
    return 1.0 if (pd_in_plant and scheme == "implicit") else 0.0


def plant_pd_split(kp, kd, damping, scheme="trapezoidal"):
    """(K_p', K_d', implicit joint damping, explicit damping) [N·m/rad, N·m·s/rad, N·m·s/rad,
    N·m·s/rad] that the plant's PD actuators and joints take for a servo of stiffness K_p,
    derivative gain K_d and back-EMF damping c under ``scheme`` (see above)."""
    if scheme not in SERVO_SCHEMES:
        raise ValueError(f"servo scheme {scheme!r} is not allowed; choose one of {', '.join(SERVO_SCHEMES)}")
    if scheme == "implicit":
        return kp, kd, damping, 0.0
    return kp, 0.5 * kd, 0.5 * damping, 0.5 * damping


def servo_history_rows(n, time_step_s, scheme="trapezoidal", rate_rule="bdf2"):
    """(servo_rows, plant_rows): the matrices (2N × 5N) that map the goal/state history
    [g_k, g_k−1, g_k−2, q[k], v[k]] to the servo's own (g, ġ) and to the (q_d, v_d) the
    plant's PD law takes under ``scheme`` (see "How the servo law meets Drake's discrete
    plant")."""
    if rate_rule not in GOAL_RATE_RULES:
        raise ValueError(f"goal rate rule {rate_rule!r} is not allowed; choose one of {', '.join(GOAL_RATE_RULES)}")
    if scheme not in SERVO_SCHEMES:
        raise ValueError(f"servo scheme {scheme!r} is not allowed; choose one of {', '.join(SERVO_SCHEMES)}")
    if not time_step_s > 0:
        raise ValueError(f"the servo's desired state needs a discrete plant step > 0 s, got {time_step_s!r}")
    eye, zero = np.eye(n), np.zeros((n, n))
    h = float(time_step_s)
    rate = [1.5 * eye / h, -2.0 * eye / h, 0.5 * eye / h] if rate_rule == "bdf2" else [eye / h, -eye / h, zero]
    servo_rows = np.block([[eye, zero, zero, zero, zero], rate + [zero, zero]])
    if scheme == "trapezoidal":  # q_d = g + h·v[k], v_d = 2ġ − v[k]
        plant_rows = np.block([[eye, zero, zero, zero, h * eye], [2 * r for r in rate] + [zero, -eye]])
    else:
        plant_rows = servo_rows
    return servo_rows, plant_rows


def servo_feedforward_rows(plant_rows, kp, kd_plant):
    """(N × 5N) map of the goal/state history to τ_ff = K_p(q_d − q[k]) + K_d'·v_d [N·m],
    the explicit part of the plant's PD law in formulation "damping"."""
    n = plant_rows.shape[0] // 2
    position = plant_rows[:n].copy()
    position[:, 3 * n:4 * n] -= np.eye(n)
    return np.diag(np.asarray(kp, dtype=float)) @ position + np.diag(np.asarray(kd_plant, dtype=float)) @ plant_rows[n:]


def goal_history(goals, q, v):
    """The history vectors [g_k, g_k−1, g_k−2, q[k], v[k]] (K, 5N) of an every-step log
    of goals (K, N) and plant state: the goals before the first sample are the holds'
    initial zeros, as in ``AddServoDesiredState``."""
    goals = np.asarray(goals, dtype=float)
    n = goals.shape[1]
    padded = np.vstack([np.zeros((2, n)), goals])
    return np.hstack([goals, padded[1:-1], padded[:-2], np.asarray(q, dtype=float), np.asarray(v, dtype=float)])


def servo_torque_from_log(goals, q, v, gains, time_step_s, scheme="trapezoidal", rate_rule="bdf2",
                          feedforward_nm=None):
    """The torque [N·m] the servos' PD law (with ``feedforward_nm``, the I term, if any)
    asks for over each logged step k → k+1 (K−1, N), inside the effort clamp, from an
    every-step log of the goals g_k and the plant state (q[k], v[k]):
    K_p(q_d − q[k]) + K_d'·v_d − (K_d' + h·K_p)·v[k+1] (+ the I term), the law's value
    before the clamp in either formulation. ``gains``: [(K_p, K_d)] per joint in SI
    (``ServoPid.plant_pd_gains``)."""
    q, v = np.asarray(q, dtype=float), np.asarray(v, dtype=float)
    n = q.shape[1]
    split = [plant_pd_split(k, d, 0.0, scheme) for k, d in gains]
    kp_plant, kd_plant = np.array([s[0] for s in split]), np.array([s[1] for s in split])
    _, plant_rows = servo_history_rows(n, time_step_s, scheme, rate_rule)
    history = goal_history(goals, q, v)[:-1]
    torque = history @ servo_feedforward_rows(plant_rows, kp_plant, kd_plant).T - (kd_plant + time_step_s * kp_plant) * v[1:]
    if feedforward_nm is not None:
        torque = torque + np.asarray(feedforward_nm, dtype=float)[:-1]
    return torque


def plant_damping_split(kp, kd, damping, time_step_s, scheme="trapezoidal"):
    """(K_d', implicit joint damping, explicit damping) [N·m·s/rad] of formulation
    "damping" for a servo of stiffness K_p, derivative gain K_d and back-EMF damping c:
    the joint damps by the back-EMF's implicit share plus the PD law's K_d' + h·K_p."""
    kp_plant, kd_plant, implicit, explicit = plant_pd_split(kp, kd, damping, scheme)
    return kd_plant, implicit + kd_plant + float(time_step_s) * kp_plant, explicit


def AddServoDesiredState(builder, goal, plant_state, n, time_step_s, scheme="trapezoidal", rate_rule="bdf2",
                         feedforward_gains=None, history=None, explicit_damping=None):
    """Adds, in C++ systems, the servos' desired state formed from the goal positions and
    returns (servo_desired, plant_desired): (g, ġ) at the goal's instant for the servo's
    own reports, and the (q_d, v_d) the plant's PD actuators take under ``scheme``.
    With ``feedforward_gains`` = (K_p', K_d') per joint, the plant's (q_d, v_d) is not
    built and the second port is τ_ff = K_p'(q_d − q[k]) + K_d'·v_d [N·m] instead
    (formulation "damping", ``servo_feedforward_rows``).

    ``goal`` is an output port of N goal positions [rad] that the plant samples at t_k;
    ``plant_state`` the plant's state (q, v) output (the trapezoidal scheme reads v[k]).
    The update at t_k takes the goals of t_k−1 and t_k−2 from a ``StepHistory``
    (``fishdrake.step_history``: a hold's value at t_k is its sample of t_k−1; a one-step
    ``DiscreteTimeDelay`` would hand over t_k−2's, which once doubled θ̇_d). ``history``:
    one that already holds "goal" (≥ 2 past samples) and "tail_state" (these two ports;
    the station shares one with the loads), default one of its own ("goal_history").
    ``explicit_damping`` (formulation "damping" only): c_e per joint [N·m·s/rad], the
    back-EMF's explicit share −c_e·v[k] added to τ_ff in the same gain (a motor torque
    like τ_ff, and the actuators' limit is lifted in that formulation), so the plant's
    applied force carries the water's loads alone."""
    servo_rows, plant_rows = servo_history_rows(n, time_step_s, scheme, rate_rule)
    if history is None:
        history = AddStepHistory(builder, time_step_s, [("goal", goal, 2), ("tail_state", plant_state, 0)],
                                 name="goal_history")
    # [g_k, g_k−1, g_k−2, q[k], v[k]] out of the history's output
    select = history.selection([("goal", 0), ("goal", 1), ("goal", 2), ("tail_state", 0)])
    servo_desired = builder.AddNamedSystem("servo_desired_state", MatrixGain(servo_rows @ select))
    if feedforward_gains is None:
        plant_side = builder.AddNamedSystem("plant_desired_state", MatrixGain(plant_rows @ select))
    else:
        rows = servo_feedforward_rows(plant_rows, *feedforward_gains)
        if explicit_damping is not None:
            rows[:, 4 * n:] -= np.diag(np.asarray(explicit_damping, dtype=float))  # −c_e·v[k]
        plant_side = builder.AddNamedSystem("servo_feedforward", MatrixGain(rows @ select))
    for gain in (servo_desired, plant_side):
        builder.Connect(history.output_port(), gain.get_input_port())
    return servo_desired.get_output_port(), plant_side.get_output_port()
