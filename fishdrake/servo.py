"""The Dynamixel XM430-W350-T in its own units: position controller and motor line.

Pure functions (numpy in, numpy out). The Drake system that wraps them is
``fishdrake.controllers.ServoPid``; the bus emulator uses the same functions, so a
gain written to an emulated servo means what it means in the simulated tail.

Model (thesis Table 3.3 gains; ROBOTIS e-Manual, XM430-W350: specifications, unit conversions, position PID gains):
  e     = (θ_desired − θ) in encoder pulses (4096 per turn)
  ė     = (θ̇_desired − θ̇) in pulses per ``derivative_time_unit_s``
  PWM   = clamp(K_P·e + K_I·∫e dt_ms + K_D·ė, ±885), K_P = P/128, K_I = I/65536, K_D = D/16
  duty  = PWM / 885
  τ     = τ_stall · (duty − ω/ω_no_load)       (torque–speed line, scaled by the duty)
  i     = (τ + b·ω) / K_t + i_standby (sign of i)  (K_t = τ_stall / i_stall = 1.78 N·m/A)

with b = τ_stall/ω_no_load − K_t²/R = 0.242 N·m·s/rad the motor's friction, R = V/i_stall
= 5.22 Ω the winding and the back-EMF constant equal to K_t (``fishdrake.energy`` derives
them; without ω, ``motor_current`` leaves the friction's share b·ω/K_t out).

The e-Manual does not say in which time unit the servo differentiates the error; a
derivative in pulses per second would make D = 250 a 47 N·m·s/rad damper, which no
XM430 has. We default to pulses per millisecond (one internal control tick) and keep the
unit a parameter (``ServoParams.derivative_time_unit_s``) so it can be identified on a rig.
"""

from dataclasses import dataclass

import numpy as np

PULSES_PER_REV = 4096
RAD_PER_PULSE = 2.0 * np.pi / PULSES_PER_REV
CENTER_PULSE = 2048  # 0 rad in Position mode (e-Manual: 2048 = 180°, the middle of 0–4095)
PWM_LIMIT = 885  # 100 % duty
VELOCITY_UNIT_RAD_S = 0.229 * 2.0 * np.pi / 60.0  # 0.229 rpm per unit
CURRENT_UNIT_A = 2.69e-3

# XM430-W350-T at 12 V (ROBOTIS e-Manual specifications: 4.1 N·m stall at 2.3 A, 46 rpm no load).
STALL_TORQUE_NM = 4.1
STALL_CURRENT_A = 2.3
NO_LOAD_SPEED_RAD_S = 46.0 * 2.0 * np.pi / 60.0  # 4.82 rad/s
STANDBY_CURRENT_A = 0.040
SERVO_MASS_KG = 0.082
SERVO_LENGTH_M = 0.0465

# How a simulated servo's law is discretized (fishdrake.controllers explains each; named here,
# below the systems, so a scenario's choice is checked without building one):
SERVO_SCHEMES = ("trapezoidal", "implicit")  # the PD law at t_k, velocity averaged / backward Euler
GOAL_RATE_RULES = ("bdf2", "backward")  # θ̇_d from the goal samples: second / first order
SERVO_PD_FORMULATIONS = ("damping", "sap")  # implicit joint damping + feed-forward / SAP's PD actuators


@dataclass
class ServoGains:
    """Position PID gains as written to the servo's control table (Dynamixel units,
    0–16383 each). Defaults: thesis Table 3.3, motor 1."""

    p: int = 800  # Position P Gain, address 84
    i: int = 0  # Position I Gain, address 82
    d: int = 0  # Position D Gain, address 80

    def __post_init__(self):
        for name in ("p", "i", "d"):
            value = getattr(self, name)
            if not (0 <= value <= 16383) or int(value) != value:
                raise ValueError(
                    f"servo gain {name.upper()}={value!r} is out of range: the XM430 "
                    "takes integers 0–16383")

    @property
    def kp(self):  # PWM per pulse
        return self.p / 128.0

    @property
    def ki(self):  # PWM per pulse·ms
        return self.i / 65536.0

    @property
    def kd(self):  # PWM per (pulse per derivative time unit)
        return self.d / 16.0


# Thesis Table 3.3 (motor 2's D is printed as 0).
THESIS_GAINS = (ServoGains(800, 0, 0), ServoGains(800, 0, 0), ServoGains(3000, 0, 250))


@dataclass
class ServoParams:
    """Motor constants of one XM430-W350-T at 12 V, and the controller's time unit."""

    stall_torque_nm: float = STALL_TORQUE_NM  # [N·m]
    stall_current_a: float = STALL_CURRENT_A  # [A]
    no_load_speed_rad_s: float = NO_LOAD_SPEED_RAD_S  # [rad/s]
    standby_current_a: float = STANDBY_CURRENT_A  # [A]
    pwm_limit: int = PWM_LIMIT  # Goal PWM / PWM Limit [0–885]
    derivative_time_unit_s: float = 1e-3  # time unit of ė (see module docstring) [s]
    integral_time_unit_s: float = 1e-3  # time unit of ∫e [s]
    supply_voltage_v: float = 12.0  # the supply the stall and no-load figures hold at [V]

    @property
    def torque_constant_nm_per_a(self):
        return self.stall_torque_nm / self.stall_current_a

    @property
    def winding_resistance_ohm(self):
        """R = V/i_stall [Ω]: at stall (ω = 0) the whole supply drives the stall current."""
        return self.supply_voltage_v / self.stall_current_a

    @property
    def friction_nm_s(self):
        """b = τ_stall/ω_no_load − K_t·K_e/R with K_e = K_t [N·m·s/rad]: the part of the
        torque–speed line's slope the winding does not make (``fishdrake.energy``)."""
        kt = self.torque_constant_nm_per_a
        return self.stall_torque_nm / self.no_load_speed_rad_s - kt * kt / self.winding_resistance_ohm


def radians_to_pulses(theta):
    """Joint angle [rad] → Goal Position value (2048 = 0 rad), not rounded."""
    return CENTER_PULSE + np.asarray(theta, dtype=float) / RAD_PER_PULSE


def pulses_to_radians(pulses):
    """Present Position value → joint angle [rad]."""
    return (np.asarray(pulses, dtype=float) - CENTER_PULSE) * RAD_PER_PULSE


def _gain_arrays(gains):
    """(K_P, K_I, K_D) as arrays for one ServoGains or a sequence of them."""
    gains = [gains] if isinstance(gains, ServoGains) else list(gains)
    return (np.array([g.kp for g in gains]), np.array([g.ki for g in gains]),
            np.array([g.kd for g in gains]))


def pid_pwm(error_rad, error_rate_rad_s, error_integral_rad_s, gains, params=ServoParams()):
    """PWM command [−885, 885] of the servo's position PID for a position error [rad],
    its rate [rad/s] and its time integral [rad·s], converted to pulses and the servo's
    time units as the firmware does."""
    e = np.asarray(error_rad, dtype=float) / RAD_PER_PULSE
    e_dot = np.asarray(error_rate_rad_s, dtype=float) / RAD_PER_PULSE * params.derivative_time_unit_s
    e_int = np.asarray(error_integral_rad_s, dtype=float) / RAD_PER_PULSE / params.integral_time_unit_s
    kp, ki, kd = _gain_arrays(gains)
    pwm = kp * e + ki * e_int + kd * e_dot
    return np.clip(pwm, -params.pwm_limit, params.pwm_limit)


def motor_torque(pwm, omega_rad_s, params=ServoParams()):
    """Output-shaft torque [N·m] of the motor at a PWM command and shaft speed, on the
    torque–speed line scaled by the duty: τ = τ_stall·(PWM/885 − ω/ω_no_load)."""
    duty = np.asarray(pwm, dtype=float) / PWM_LIMIT
    return params.stall_torque_nm * (duty - np.asarray(omega_rad_s, dtype=float) / params.no_load_speed_rad_s)


def motor_current(torque_nm, params=ServoParams(), omega_rad_s=None):
    """Motor current [A] that produces ``torque_nm`` at the shaft, with the standby current
    added (Present Current reads the supply side), signed like the winding current: the
    winding's (τ + b·ω)/K_t at shaft speed ``omega_rad_s`` (the friction b·ω is torque the
    winding makes that the shaft does not see), τ/K_t without it."""
    torque_nm = np.asarray(torque_nm, dtype=float)
    if omega_rad_s is not None:
        torque_nm = torque_nm + params.friction_nm_s * np.asarray(omega_rad_s, dtype=float)
    return torque_nm / params.torque_constant_nm_per_a + np.sign(torque_nm) * params.standby_current_a
