"""The energy account of a run: what each servo draws from the supply and where it goes.

Pure functions (numpy in, numpy out, SI units) on a run's every-step log; the loop
computes none of it (``simulate.signals_from_raw`` calls ``energy_signals_from_raw``
after the run, ``simulate.run`` puts ``energy_account``'s figures in the summary).

The XM430-W350-T's electrical model, from the e-Manual's 12 V figures (stall torque
τ_s = 4.1 N·m at I_s = 2.3 A, no-load speed ω₀ = 46 rpm = 4.82 rad/s, standby 40 mA):

  * Winding resistance: at stall (ω = 0) the whole supply V drives I_s through the
    winding, so R = V/I_s = 12/2.3 = 5.22 Ω.
  * Torque constant (at the output shaft, gearbox included) K_t = τ_s/I_s = 1.78 N·m/A,
    and the back-EMF constant K_e = K_t = 1.78 V·s/rad (the same constant in SI units:
    a motor's power conversion K_e·ω·i = K_t·i·ω).
  * With those alone the servo would run free at V/K_e = 6.73 rad/s = 64.3 rpm; the
    manual says 46 rpm (−28 %). The servo law's torque–speed line τ = τ_s·(duty − ω/ω₀)
    (``fishdrake.servo``) has the slope c = τ_s/ω₀ = 0.851 N·m·s/rad; the winding
    accounts for K_t·K_e/R = 0.609 of it, and the rest, b = c − K_t·K_e/R =
    0.242 N·m·s/rad, is the motor's other loss: a viscous friction (gearbox, bearings)
    that brings the free speed down to the manual's. This is the choice where the
    manual is silent (``MotorElectrics.back_emf_constant_v_s`` overrides K_e; K_e = V/ω₀
    makes b = 0).
  * Winding: duty·V = R·i + K_e·ω; output torque τ = K_t·i − b·ω (the same line).
    Hence duty·V·i = R·i² + b·ω² + τ·ω: the winding's electrical power is copper loss
    plus friction loss plus the shaft's mechanical power, per joint at every instant.
  * Supply: an ideal H-bridge draws duty·i from it, so the electrical input power is
    P_el = duty·V·i + V·I_standby (the standby draw is always there). P_el is signed: a
    back-driven servo (τ·ω < 0) returns power to the supply in this linear model.
    The current here, i = (τ + b·ω)/K_t, is ``servo.motor_current``'s at the shaft speed
    (the Present Current model, which adds the standby current signed like i).

Power into the water: minus the water's loads' power on the tail's joints (the
hydrodynamic joint torques of ``forces.TailHydrodynamics`` times the joint rates); for
the free swimmer also minus the base joint's generalized force times its velocity (the
tail's resultant carried to the body and the forebody's own loads). Mechanical power
at the joint: the plant's applied motor torque (the servo law, clamped at the stall
torque, less the back-EMF damping as the plant applies it) times the joint rate at the
instant the law and the loads act, t_k: ½(v[k] + v[k+1]) for the plant step k → k+1. The
whole-period balances::

    Σ P_mech·h = Σ P_water·h + ΔKE,    Σ P_el·h = Σ (P_mech + P_cu + P_friction + P_standby)·h

are identities of the exact dynamics and are checked on the discrete plant
(``energy_balance``; first order in the step there).

Useful power and efficiency (``energy_account``):

  * free swimming: the thrust's power P_useful = ⟨T·u⟩ with T the Lighthill reactive
    thrust and u the body's surge speed; Froude efficiency η = P_useful/P_mech (the
    propulsor's thrust power over its shaft power); cost of transport
    CoT = P_el/(m·g·U) with m the whole swimmer (forebody plus tail) and U = ⟨u⟩.
  * tethered (the rig): the stream speed is U = 0, so by Lighthill's useful/wasted
    split nothing is useful (T·U = 0) and all the power put into the water is wasted
    (shed into the wake): η = 0. The rig's figure of merit is then the thrust per shaft
    watt ⟨T⟩/P_mech [N/W]; beside it the thrust's power at the speed the swim dynamics
    predict from it, ⟨T⟩·U_predicted, and the predicted CoT P_el/(m·g·U_predicted)
    (labelled "predicted": the rig does not swim).
"""

from dataclasses import dataclass, field

import numpy as np

from fishdrake import ports, servo

GRAVITY_M_S2 = 9.81


@dataclass
class MotorElectrics:
    """One XM430's electrical constants, derived from ``ServoParams`` and the supply.

    ``back_emf_constant_v_s`` None → K_t (the SI equality; module docstring)."""

    params: servo.ServoParams = field(default_factory=servo.ServoParams)
    supply_voltage_v: float = 12.0  # the e-Manual's stall figures are at 12 V [V]
    back_emf_constant_v_s: float = None  # K_e [V·s/rad]

    def __post_init__(self):
        if not np.isfinite(self.supply_voltage_v) or self.supply_voltage_v <= 0:
            raise ValueError(f"supply_voltage_v = {self.supply_voltage_v!r} must be finite and > 0 V")
        if self.back_emf_constant_v_s is not None and not (
                np.isfinite(self.back_emf_constant_v_s) and 0 < self.back_emf_constant_v_s <= self.line_limit_v_s):
            raise ValueError(f"back_emf_constant_v_s = {self.back_emf_constant_v_s!r} must be in (0, "
                             f"{self.line_limit_v_s:.4g}] V·s/rad (V/ω₀: beyond it the friction would be negative)")

    @property
    def resistance_ohm(self):
        """R = V/I_stall [Ω]: at stall the whole supply drives the stall current."""
        return self.supply_voltage_v / self.params.stall_current_a

    @property
    def torque_constant_nm_a(self):
        return self.params.torque_constant_nm_per_a

    @property
    def back_emf_v_s(self):
        return self.torque_constant_nm_a if self.back_emf_constant_v_s is None else float(self.back_emf_constant_v_s)

    @property
    def line_limit_v_s(self):
        """V/ω₀: the K_e that would leave no friction [V·s/rad]."""
        return self.supply_voltage_v / self.params.no_load_speed_rad_s

    @property
    def line_damping_nm_s(self):
        """The torque–speed line's slope c = τ_s/ω₀ [N·m·s/rad]."""
        return self.params.stall_torque_nm / self.params.no_load_speed_rad_s

    @property
    def friction_nm_s(self):
        """b = c − K_t·K_e/R [N·m·s/rad]: the motor's viscous loss."""
        return self.line_damping_nm_s - self.torque_constant_nm_a * self.back_emf_v_s / self.resistance_ohm

    @property
    def ideal_no_load_speed_rad_s(self):
        """V/K_e [rad/s]: the free speed without the friction (64.3 rpm against the manual's 46)."""
        return self.supply_voltage_v / self.back_emf_v_s


def winding_current_a(duty, omega_rad_s, electrics=MotorElectrics()):
    """i = (duty·V − K_e·ω)/R [A] of the winding at a duty (PWM/885) and shaft speed."""
    e = electrics
    return (np.asarray(duty, dtype=float) * e.supply_voltage_v - e.back_emf_v_s * np.asarray(omega_rad_s)) \
        / e.resistance_ohm


def servo_powers(duty, torque_nm, omega_rad_s, electrics=MotorElectrics()):
    """Per servo [W]: {"electrical": duty·V·i + V·I_sb, "copper": R·i², "friction": b·ω²,
    "standby": V·I_sb, "mechanical": τ·ω} with i the winding current at (duty, ω) and τ
    the shaft torque actually applied. Electrical = the other four when τ = K_t·i − b·ω."""
    duty, omega = np.asarray(duty, dtype=float), np.asarray(omega_rad_s, dtype=float)
    e = electrics
    i = winding_current_a(duty, omega, e)
    standby = np.full(np.shape(duty), e.supply_voltage_v * e.params.standby_current_a)
    return {"electrical": duty * e.supply_voltage_v * i + standby, "copper": e.resistance_ohm * i**2,
            "friction": e.friction_nm_s * omega**2, "standby": standby,
            "mechanical": np.asarray(torque_nm, dtype=float) * omega}


def harmonic_joint_means(amplitude_rad, frequency_hz, inertia_kg_m2, water_damping_nm_s, electrics=MotorElectrics()):
    """Closed form: the period means [W] of one servo driving θ = A·sin Ωt exactly against
    an inertia J and a linear water damper c_w (τ = J·θ̈ + c_w·θ̇), by
    ⟨τω⟩ = ½c_w A²Ω², ⟨ω²⟩ = ½A²Ω², ⟨τ²⟩ = ½A²Ω²(J²Ω² + c_w²), i = (τ + bω)/K_t,
    ⟨P_el⟩ = R⟨i²⟩ + K_e⟨ωi⟩ + V·I_sb. Returns the ``servo_powers`` keys plus "water"."""
    e = electrics
    w = 2 * np.pi * frequency_hz
    a2 = amplitude_rad**2
    tw, ww = 0.5 * water_damping_nm_s * a2 * w**2, 0.5 * a2 * w**2
    tt = 0.5 * a2 * w**2 * (inertia_kg_m2**2 * w**2 + water_damping_nm_s**2)
    b, kt = e.friction_nm_s, e.torque_constant_nm_a
    ii = (tt + 2 * b * tw + b**2 * ww) / kt**2
    wi = (tw + b * ww) / kt
    standby = e.supply_voltage_v * e.params.standby_current_a
    return {"electrical": e.resistance_ohm * ii + e.back_emf_v_s * wi + standby, "copper": e.resistance_ohm * ii,
            "friction": b * ww, "standby": standby, "mechanical": tw, "water": tw}


def electrics_from(scenario):
    """The scenario's servo constants (``ServoParams`` defaults, its derivative unit) at 12 V."""
    return MotorElectrics(servo.ServoParams(derivative_time_unit_s=scenario.servo.derivative_time_unit_s))


def applied_motor_torque(scenario, goals, q, v):
    """(τ_m (K−1, N) [N·m], duty (K−1, N)) over each step k → k+1 of an every-step log from
    t = 0: the servo law the plant runs (P, D and I; ``controllers.servo_torque_from_log``)
    clamped at the stall torque (the ±885 PWM clamp) and its duty, less the back-EMF
    damping c = τ_s/ω₀ as the plant applies it (its implicit share on v[k+1], the explicit
    one on v[k]: ``controllers.plant_pd_split``). None unless the plant runs the
    Dynamixel law (``servo.pd_in_plant``)."""
    from fishdrake.controllers import plant_pd_split, servo_torque_from_log
    from fishdrake.station import servo_pid_from, tail_design_from

    if scenario.servo.controller != "dynamixel" or not scenario.servo.pd_in_plant:
        return None
    controller, driver = servo_pid_from(scenario), scenario.driver
    design = tail_design_from(scenario)
    integral = controller.integral_torque_from_log(goals, q) if controller.has_integral else None
    law = servo_torque_from_log(goals, q, v, controller.plant_pd_gains(), driver.time_step_s, driver.servo_scheme,
                                driver.goal_rate, integral)
    clamped = np.clip(law, -design.effort_limit_nm, design.effort_limit_nm)
    _, _, implicit, explicit = plant_pd_split(0.0, 0.0, design.joint_damping_nm_s, driver.servo_scheme)
    torque = clamped - implicit * v[1:] - explicit * v[:-1]
    return torque, clamped / controller.params.stall_torque_nm


#: The every-step power signals (``energy_signals_from_raw``), each (samples, N) [W] per
#: joint, "energy.base" (samples, 1) for the free swimmer's base joint.
POWER_SIGNALS = ("energy.electrical", "energy.copper", "energy.friction", "energy.standby", "energy.mechanical",
                 "energy.water")


def energy_signals_from_raw(scenario, raw, layout, base=None):
    """The power signals [W] of a simulated run from its every-step raw log (``RunLogs``
    with the goals, ``sim.state``, ``sim.hydrodynamics``, and ``sim.swimmer_state`` when
    free), on the samples ``simulate.signals_from_raw`` keeps (all but the first and the
    last): row k holds the powers over the step k → k+1. Also ``sim.swimmer_state`` kept
    (for the kinetic energy). Empty when the plant does not run the Dynamixel law."""
    n = len(scenario.tail.link_lengths_m)
    state, loads = raw["sim.state"], raw["sim.hydrodynamics"]
    q, v = state[:, :n], state[:, n:]
    applied = applied_motor_torque(scenario, raw[ports.POSITION_COMMANDED], q, v)
    if applied is None:
        return {}
    torque, duty = applied
    # The plant's v[k+1] is the step's mean rate (t_k+½) and the law and the loads act at t_k
    # (``controllers``: "How the servo law meets Drake's discrete plant"): the rate at t_k is
    # the mean of the two, which makes Σ power·h telescope to the kinetic energy's change.
    omega = 0.5 * (v[1:] + v[:-1])
    powers = servo_powers(duty, torque, omega, electrics_from(scenario))
    water = -loads[:-1, layout["generalized_force"]] * omega
    signals = {f"energy.{name}": value[1:] for name, value in powers.items()}
    signals["energy.water"] = water[1:]
    if "sim.swimmer_state" in raw.signals and "base_force" in layout:
        body = raw["sim.swimmer_state"]
        nb = body.shape[1] // 2
        signals["energy.base"] = -np.sum(loads[:-1, layout["base_force"]] * 0.5 * (body[1:, nb:] + body[:-1, nb:]),
                                         axis=1)[1:, None]
        signals["sim.swimmer_state"] = body[1:-1]
    return signals


def _kinetic_energy_function(scenario):
    """KE(x_tail, x_body) [J] of the scenario's plant (the tail on the rig or on the
    swimming body), from a continuous MultibodyPlant of the same model."""
    from pydrake.multibody.parsing import Parser
    from pydrake.multibody.plant import MultibodyPlant

    from fishdrake.station import add_swimmer, swim_params_from, tail_design_from
    from fishdrake.tail_model import make_tail_urdf

    design = tail_design_from(scenario)
    plant = MultibodyPlant(0.0)
    (model,) = Parser(plant).AddModelsFromString(make_tail_urdf(design), "urdf")
    swimmer = None
    if scenario.coupling == "free":
        swimmer, _ = add_swimmer(plant, swim_params_from(scenario), scenario.swim.lateral_dynamics)
    else:
        plant.WeldFrames(plant.world_frame(), plant.GetFrameByName("tail_base"))
    plant.Finalize()
    context = plant.CreateDefaultContext()

    def kinetic(x_tail, x_body=None):
        plant.SetPositionsAndVelocities(context, model, x_tail)
        if swimmer is not None:
            plant.SetPositionsAndVelocities(context, swimmer, x_body)
        return plant.CalcKineticEnergy(context)

    return kinetic


def swimmer_mass_kg(scenario):
    """The whole swimmer's mass [kg]: the forebody (``swim.body_mass_kg``) and the tail
    (``TailDesign.total_mass_kg``), without added mass."""
    from fishdrake.station import swim_params_from, tail_design_from

    return swim_params_from(scenario).body_mass_kg + tail_design_from(scenario).total_mass_kg


def _steps_in(time_s, start_s, end_s):
    """Indices of the samples that start the steps inside [start_s, end_s], and the end's."""
    t = np.asarray(time_s)
    a = int(np.argmin(np.abs(t - start_s)))
    b = int(np.argmin(np.abs(t - end_s)))
    return a, b


def energy_balance(scenario, fine, start_s, end_s):
    """The period means [W] over the steps in [start_s, end_s] of an every-step log with
    the power signals, and the two balances' residuals [% of the mean mechanical and
    electrical power]: mechanical − (water (+ base) + ΔKE/T) and electrical − (mechanical
    + copper + friction + standby), all summed over the joints."""
    a, b = _steps_in(fine.time_s, start_s, end_s)
    if b <= a:
        raise ValueError(f"the window [{start_s:g}, {end_s:g}] s holds no step of the log")
    span = fine.time_s[b] - fine.time_s[a]
    step = span / (b - a)
    means = {name.split(".")[1]: float(np.sum(fine[name][a:b])) * step / span
             for name in POWER_SIGNALS + ("energy.base",) if name in fine.signals}
    n = len(scenario.tail.link_lengths_m)
    x_tail = np.hstack([fine[ports.POSITION_MEASURED], fine[ports.VELOCITY_MEASURED]])
    kinetic = _kinetic_energy_function(scenario)
    body = fine["sim.swimmer_state"] if "sim.swimmer_state" in fine.signals else None
    ke = [kinetic(x_tail[k], None if body is None else body[k]) for k in (a, b)]
    means["kinetic_change"] = (ke[1] - ke[0]) / span
    into_water = means["water"] + means.get("base", 0.0)
    mechanical_residual = means["mechanical"] - into_water - means["kinetic_change"]
    electrical_residual = means["electrical"] - sum(means[k] for k in ("mechanical", "copper", "friction", "standby"))
    means["mechanical_residual_percent"] = 100.0 * mechanical_residual / abs(means["mechanical"])
    means["electrical_residual_percent"] = 100.0 * electrical_residual / abs(means["electrical"])
    means["joints"] = n
    return means


def energy_account(scenario, fine, start_s, end_s, mean_thrust_n=float("nan"), predicted_speed_m_s=float("nan")):
    """A run's energy figures over [start_s, end_s] (whole periods) of its every-step log
    ``fine``: a flat dict of period means, named with their units, per joint (lists) and
    in total, the balance residuals, and the useful power, Froude efficiency and cost of
    transport as the module docstring defines them. ``mean_thrust_n``: the load cell's
    mean (the rig's thrust); ``predicted_speed_m_s``: the speed the swim dynamics give the
    tethered thrust (the summary's steady speed). Empty when the log has no power signals."""
    if "energy.electrical" not in fine.signals:
        return {}
    balance = energy_balance(scenario, fine, start_s, end_s)
    a, b = _steps_in(fine.time_s, start_s, end_s)
    per_joint = {name: np.mean(fine[f"energy.{name}"][a:b], axis=0) for name in
                 ("electrical", "copper", "friction", "standby", "mechanical", "water")}
    account = {f"{name}_power_per_joint_w": [float(x) for x in value] for name, value in per_joint.items()}
    for name in ("electrical", "copper", "friction", "standby", "mechanical", "water"):
        account[f"{name}_power_w"] = float(balance[name])
    account["base_power_into_water_w"] = float(balance.get("base", 0.0))
    account["kinetic_energy_change_w"] = float(balance["kinetic_change"])
    account["mechanical_balance_residual_percent"] = float(balance["mechanical_residual_percent"])
    account["electrical_balance_residual_percent"] = float(balance["electrical_residual_percent"])
    swing = float(np.mean(np.sum(np.abs(fine["energy.mechanical"][a:b]), axis=1)))
    account["mechanical_power_swing_w"] = swing  # ⟨Σ|τ·ω|⟩: the scale the mean is a small part of
    account["mechanical_balance_residual_of_swing_percent"] = float(
        balance["mechanical_residual_percent"] * abs(balance["mechanical"]) / swing) if swing > 0 else float("nan")
    mass = swimmer_mass_kg(scenario)
    account["swimmer_mass_kg"] = mass
    electrical, mechanical = account["electrical_power_w"], account["mechanical_power_w"]
    if scenario.coupling == "free":
        u = fine["swim_state"][a:b, 3]
        thrust = fine["sim.lighthill_thrust"][a:b, 0]
        speed = float(np.mean(u))
        useful = float(np.mean(thrust * u))
        account.update(speed_m_s=speed, useful_power_w=useful, useful_basis="⟨T·u⟩, T the Lighthill thrust",
                       froude_efficiency=useful / mechanical if mechanical > 0 else float("nan"),
                       cost_of_transport=electrical / (mass * GRAVITY_M_S2 * speed) if speed > 0 else float("nan"),
                       mechanical_cost_of_transport=mechanical / (mass * GRAVITY_M_S2 * speed) if speed > 0
                       else float("nan"))
    else:
        u = float(predicted_speed_m_s)
        account.update(speed_m_s=0.0, useful_power_w=0.0,
                       useful_basis="tethered, U = 0: nothing useful (Lighthill), all the power into the water wasted",
                       froude_efficiency=0.0, cost_of_transport=float("nan"), mechanical_cost_of_transport=float("nan"),
                       thrust_per_mechanical_watt_n_w=mean_thrust_n / mechanical if mechanical > 0 else float("nan"),
                       thrust_per_electrical_watt_n_w=mean_thrust_n / electrical if electrical > 0 else float("nan"),
                       predicted_speed_m_s=u, predicted_useful_power_w=mean_thrust_n * u,
                       predicted_cost_of_transport=electrical / (mass * GRAVITY_M_S2 * u) if u > 0 else float("nan"))
    e = electrics_from(scenario)
    account.update(supply_voltage_v=e.supply_voltage_v, winding_resistance_ohm=e.resistance_ohm,
                   back_emf_constant_v_s=e.back_emf_v_s, friction_nm_s=e.friction_nm_s)
    return account


#: (label, key, scale) of the summary's energy table, per joint and total (``energy_rows``).
ENERGY_ROWS = (("electrical input P_el = duty·V·i + V·I_sb (W)", "electrical"),
               ("  copper loss R·i² (W)", "copper"), ("  friction loss b·ω² (W)", "friction"),
               ("  standby V·I_sb (W)", "standby"), ("  mechanical at the joint τ·ω (W)", "mechanical"),
               ("    into the water (W)", "water"))


def energy_rows(account):
    """(headers, rows) of the summary's energy table: each power per joint and in total."""
    if not account:
        return [], []
    n = len(account["electrical_power_per_joint_w"])
    headers = ["energy (window means)"] + [f"joint {j + 1}" for j in range(n)] + ["total"]
    rows = [[label] + account[f"{key}_power_per_joint_w"] + [account[f"{key}_power_w"]] for label, key in ENERGY_ROWS]
    if account.get("base_power_into_water_w"):
        rows.append(["    into the water by the body's motion (W)"] + [None] * n + [account["base_power_into_water_w"]])
    rows.append(["    kinetic energy change (W)"] + [None] * n + [account["kinetic_energy_change_w"]])
    return headers, rows


def energy_lines(account):
    """The summary's energy lines below its table: efficiency, cost of transport, the
    balance residuals and the motor constants."""
    if not account:
        return []
    lines = []
    if account["speed_m_s"] > 0:
        lines.append(f"useful power {account['useful_basis']}: {account['useful_power_w'] * 1e3:.2f} mW; Froude "
                     f"efficiency P_useful/P_mech = {account['froude_efficiency']:.3f}; cost of transport "
                     f"P_el/(m·g·U) = {account['cost_of_transport']:.2f} (m = {account['swimmer_mass_kg']:.3f} kg, "
                     f"U = {account['speed_m_s'] * 100:.2f} cm/s; mechanical {account['mechanical_cost_of_transport']:.3f})")
    else:
        lines.append(f"useful power: {account['useful_basis']}; thrust per shaft watt "
                     f"{account['thrust_per_mechanical_watt_n_w']:.3f} N/W, per electrical watt "
                     f"{account['thrust_per_electrical_watt_n_w'] * 1e3:.2f} mN/W; at the speed the swim dynamics "
                     f"predict ({account['predicted_speed_m_s'] * 100:.2f} cm/s) the thrust's power would be "
                     f"{account['predicted_useful_power_w'] * 1e3:.2f} mW and the cost of transport "
                     f"{account['predicted_cost_of_transport']:.2f} (predicted, m = {account['swimmer_mass_kg']:.3f} kg)")
    lines.append(f"energy balance over the window: mechanical − (into the water + ΔKE) = "
                 f"{account['mechanical_balance_residual_percent']:+.3f} % of the mean "
                 f"({account['mechanical_balance_residual_of_swing_percent']:+.3f} % of ⟨Σ|τ·ω|⟩ = "
                 f"{account['mechanical_power_swing_w']:.3g} W); electrical − (mechanical + losses) = "
                 f"{account['electrical_balance_residual_percent']:+.2g} %")
    lines.append(f"motor model (fishdrake.energy): V = {account['supply_voltage_v']:g} V, R = V/I_stall = "
                 f"{account['winding_resistance_ohm']:.2f} Ω, K_e = K_t = {account['back_emf_constant_v_s']:.2f} V·s/rad, "
                 f"friction b = τ_s/ω₀ − K_t·K_e/R = {account['friction_nm_s']:.3f} N·m·s/rad")
    return lines
