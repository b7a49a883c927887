"""The simulated tail's step → 0 limit against a separately written continuous-time model
of the pinned chain with the XM430 law (``reference_chain``): the load cell's mean, the
Lighthill mean, each joint's amplitude and lag (issue: "The servo law exact …")."""

import numpy as np
import pytest

from fishdrake import ports
from fishdrake.kinematics import fit_first_harmonic
from fishdrake.scenario import load_scenario
from fishdrake.simulate import reference_positions, run
from reference_chain import PlanarChain, si_gains, simulate_reference

CASES = {"trevally": ("trevally", ""), "butterfish": ("butterfish", ""), "boxfish": ("boxfish", ""),
         "trevally_amplitude_1.3": ("trevally", "amplitude_scale: 1.3")}


def _drake(species, extra, divisor):
    """Summary and (amplitude ratio, lag [deg]) per joint of the diagram at the shipped
    step / ``divisor``."""
    def scenario_with(*fields):
        return load_scenario(scenario_name=species, scenario_text="{" + ", ".join(f for f in fields if f) + "}")

    step = run(scenario_with("duration_s: 12", extra)).summary.time_step_s / divisor
    scenario = scenario_with("duration_s: 12", extra,
                             f"driver: !SimulatedTail {{time_step_s: {step}, min_steps_per_period: 0}}")
    result = run(scenario)
    s, logs = result.summary, result.logs
    window = logs.time_s >= s.window_s[0] - 1e-9
    t = logs.time_s[window]
    frequency = 1.0 / (s.window_s[1] - s.window_s[0]) * s.window_periods
    _, a_goal, p_goal = fit_first_harmonic(t, reference_positions(scenario, t), frequency)
    _, a_q, p_q = fit_first_harmonic(t, logs[ports.POSITION_MEASURED][window], frequency)
    with np.errstate(divide="ignore", invalid="ignore"):
        ratio = a_q / a_goal
    lag = np.rad2deg((p_goal - p_q + np.pi) % (2 * np.pi) - np.pi)
    return s, ratio, lag


@pytest.mark.parametrize("case", sorted(CASES))
def test_the_diagrams_limit_is_the_continuous_xm430_chain(case):
    species, extra = CASES[case]
    reference = simulate_reference(load_scenario(scenario_name=species, scenario_text=f"{{{extra}}}"),
                                   periods_after_ramp=3, samples_per_period=1000, rtol=1e-9, atol=1e-11)
    assert reference.period_change < 1e-6  # the reference is at its periodic steady state
    (fine, ratio_fine, lag_fine), (finer, ratio_finer, lag_finer) = (_drake(species, extra, k) for k in (4, 8))
    # The scheme is second order (test_convergence prints the order): extrapolate with it.
    limit = {name: getattr(finer, name) + (getattr(finer, name) - getattr(fine, name)) / 3
             for name in ("mean_thrust_n", "mean_lighthill_thrust_n")}
    assert limit["mean_thrust_n"] == pytest.approx(reference.mean_load_cell_n, rel=5e-3)
    assert limit["mean_lighthill_thrust_n"] == pytest.approx(reference.mean_lighthill_n, rel=5e-3)
    ref_ratio, ref_lag = reference.amplitude_ratio_and_lag_deg()
    moving = np.isfinite(ratio_finer) & (np.abs(reference.goal).max(axis=0) > 1e-6)
    with np.errstate(invalid="ignore"):  # the boxfish's idle joints have no amplitude to compare
        ratio = ratio_finer + (ratio_finer - ratio_fine) / 3
        lag = lag_finer + (lag_finer - lag_fine) / 3
    np.testing.assert_allclose(ratio[moving], ref_ratio[moving], rtol=5e-3)
    np.testing.assert_allclose(lag[moving], ref_lag[moving], atol=0.05)


def test_reference_chain_dynamics_against_the_plant():
    """The reference's mass matrix and velocity-product terms against MultibodyPlant's
    for a 3- and a 5-link chain (so the reference is an independent check of the diagram,
    not a copy with a shared mistake)."""
    from pydrake.multibody.parsing import Parser
    from pydrake.multibody.plant import MultibodyPlant

    from fishdrake.tail_model import TailDesign, make_tail_urdf

    rng = np.random.default_rng(11)
    for design in (TailDesign(), TailDesign(link_lengths_m=(0.05,) * 5, fin_chord_m=0.03)):
        plant = MultibodyPlant(0.0)
        Parser(plant).AddModelsFromString(make_tail_urdf(design), "urdf")
        plant.WeldFrames(plant.world_frame(), plant.GetFrameByName("tail_base"))
        plant.mutable_gravity_field().set_gravity_vector([0, 0, 0])
        plant.Finalize()
        context = plant.CreateDefaultContext()
        chain = PlanarChain(design)
        q, v = rng.uniform(-1, 1, chain.n), rng.uniform(-3, 3, chain.n)
        plant.SetPositions(context, q)
        plant.SetVelocities(context, v)
        M, b, _, _ = chain.dynamics_terms(q, v)
        np.testing.assert_allclose(M, plant.CalcMassMatrix(context), rtol=1e-7, atol=1e-12)
        np.testing.assert_allclose(b, plant.CalcBiasTerm(context), rtol=1e-6, atol=1e-10)


def test_reference_servo_gains_from_the_e_manual():
    # P = 800: K_P = 6.25 PWM per pulse → 6.25 · 4096/2π pulses per rad · 4.1/885 N·m per PWM.
    kp, ki, kd = si_gains([800], [65536], [16])
    assert kp[0] == pytest.approx(6.25 * 651.8986 * 4.1 / 885, rel=1e-6)
    assert ki[0] == pytest.approx(651.8986 / 1e-3 * 4.1 / 885, rel=1e-6)
    assert kd[0] == pytest.approx(651.8986 * 1e-3 * 4.1 / 885, rel=1e-6)
