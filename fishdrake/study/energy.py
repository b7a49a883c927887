"""What a study design costs in watts, and the recommendation objective "speed_per_watt".

The servos' electrical input for a design's motion (issue 30): the chain's joint torques
over one period of the motion (``models.PlanarTail.chain_loads``, the tail on the rig as
the study's torque check has it, U = 0), the duty the XM430's law needs for each torque,
duty = (τ + c·ω)/τ_stall (c = τ_stall/ω_no-load, the torque–speed line), and
``fishdrake.energy.servo_powers`` (copper, friction, standby and shaft power; the
electrical input their sum). ``speed_per_watt`` = the design's speed (``DesignCheck.speed_m_s``)
over its period-mean electrical input [m/s per W]: the most speed for the power drawn,
which ``answer.recommended_designs(objective="speed_per_watt")`` maximizes. The motion is
the one the study's check uses (the servos' response); the figures are the rig's, at the
study's virtual mass (``DesignResult.virtual_mass_kg_m``) and ``hydro`` (default the
schema's ``HydroConfig``, the study's own default).
"""

import numpy as np

from fishdrake import energy, servo
from fishdrake.planar_dynamics import value_of

#: Samples per period of the power's means (the study's check uses 128).
POWER_SAMPLES = 128


def drive_servo_powers(link_lengths_m, drive, virtual_mass_kg_m, hydro=None, samples=POWER_SAMPLES,
                       electrics=None):
    """Period means [W], summed over the servos, of ``energy.servo_powers`` for a harmonic
    ``drive`` of a tail with these link lengths (module docstring), and "per_joint":
    the electrical input of each servo [W]."""
    from fishdrake.study.measures import harmonic_trajectory
    from fishdrake.study.models import PlanarTail

    electrics = energy.MotorElectrics() if electrics is None else electrics
    trajectory = harmonic_trajectory(drive, samples)
    chain = PlanarTail(link_lengths_m, hydro, virtual_mass_kg_m).chain_loads(trajectory.q, trajectory.v,
                                                                             trajectory.vdot)
    tau, omega = np.asarray(value_of(chain.tau), dtype=float), np.asarray(value_of(trajectory.v), dtype=float)
    params = electrics.params
    duty = (tau + params.stall_torque_nm / params.no_load_speed_rad_s * omega) / params.stall_torque_nm
    powers = energy.servo_powers(duty, tau, omega, electrics)
    means = {name: float(np.mean(np.sum(value, axis=1))) for name, value in powers.items()}
    means["per_joint"] = np.mean(powers["electrical"], axis=0)
    return means


def design_electrical_power_w(result, design, hydro=None):
    """A study design's period-mean electrical input [W] (``drive_servo_powers``)."""
    return drive_servo_powers(design.lengths_m, design.drive, result.virtual_mass_kg_m, hydro)["electrical"]


def speed_per_watt(result, design, hydro=None):
    """The design's speed over its electrical input [m/s per W] (module docstring)."""
    return float(design.check.speed_m_s / design_electrical_power_w(result, design, hydro))
