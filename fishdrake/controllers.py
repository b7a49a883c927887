"""The servo's position controller as a Drake system (thesis §3.2.1, Table 3.3).

``ServoPid`` runs the Dynamixel law of ``fishdrake.servo`` in the servo's own units, so
the gains in a scenario are the numbers written to the real control table.
"""

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.systems.framework import LeafSystem, ValueProducer

from fishdrake import servo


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
    ``params.derivative_time_unit_s``:
        PWM = clamp(P/128·e + I/65536·∫e + D/16·ė, ±885),  duty = PWM/885,
        τ_motor = τ_stall·(duty − ω/ω_no_load).
    ``control`` [N·m] is the duty part τ_stall·duty. The −τ_stall·ω/ω_no_load part is
    the tail model's joint damping (``TailDesign.joint_damping_nm_s``), which Drake's
    discrete solver integrates implicitly — the motor's back-EMF is far stiffer than an
    explicit 1 ms step could carry on the light caudal link. ``current`` [A] is the
    whole motor torque over K_t (``servo.motor_current``); ``pwm`` the clamped command.
    ``estimated_state`` and ``desired_state`` are (θ, θ̇) of the N joints [rad, rad/s].
    The integral ∫e is a discrete state advanced every ``integral_period_s``.

    ``pd_in_plant=True`` splits the same law between this system and the plant: the P
    and D terms become the gains of the plant's PD-controlled actuators
    (``plant_pd_gains``: the servo gains in SI, applied by Drake's discrete solver
    implicitly at the next step, clamped at the stall torque = the ±885 PWM clamp), and
    ``control`` carries only the I term as feed-forward. ``pwm`` and ``current`` still
    report the whole law. Implicit, the stiff caudal servo (70 N·m/rad on a 4.5e-4 kg·m²
    link) stays stable at 5 ms steps, where the explicit law needs ≤ 2 ms.
    """

    def __init__(self, gains, params=None, integral_period_s=1e-3, pd_in_plant=False):
        super().__init__()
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
            pwm += self._ki_rad * context.get_discrete_state(self._integral).get_value()
        cache_value.set_value(np.clip(pwm, -self._pwm_limit, self._pwm_limit))

    def _pwm(self, context):
        return self._pwm_cache.Eval(context)

    def _update_integral(self, context, discrete_state):
        e, _, _ = self._errors(context)
        integral = context.get_discrete_state(self._integral).get_value() + e * self._integral_period
        discrete_state.get_mutable_vector(self._integral).SetFromVector(integral)

    def _calc_control(self, context, output):
        if self.pd_in_plant:  # only the I term; the plant applies P and D
            if self._any_integral:
                integral = context.get_discrete_state(self._integral).get_value()
                pwm = np.clip(self._ki_rad * integral, -self._pwm_limit, self._pwm_limit)
                output.SetFromVector(self.params.stall_torque_nm * pwm / servo.PWM_LIMIT)
            else:
                output.SetFromVector(np.zeros(self._n))
            return
        output.SetFromVector(self.params.stall_torque_nm * self._pwm(context) / servo.PWM_LIMIT)

    def needs_control_port(self):
        """False when the plant runs P and D and there is no I term: ``control`` is then
        identically zero and the plant need not pull it each step."""
        return not self.pd_in_plant or self._any_integral

    def plant_pd_gains(self):
        """[(Kp [N·m/rad], Kd [N·m·s/rad])] per joint for the plant's PD actuators."""
        kp, _, kd = dynamixel_to_si_gains(self.gains, self.params)
        return list(zip(kp, kd))

    def _calc_pwm(self, context, output):
        output.SetFromVector(self._pwm(context))

    def _calc_current(self, context, output):
        _, _, omega = self._errors(context)
        torque = servo.motor_torque(self._pwm(context), omega, self.params)
        output.SetFromVector(servo.motor_current(torque, self.params))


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
