"""Results a researcher can trust: the fitted headline run, the sensed load cell, honest
windows, free swimming (issue: "Results a researcher can trust")."""

import dataclasses
import math

import numpy as np
import pytest
from scipy.signal import butter, freqz

from fishdrake.hydrodynamics import tail_loads
from fishdrake.scenario import load_scenario, scenario_names
from fishdrake.sensors import LoadCellSensor, sense_load_cell
from fishdrake.simulate import check_window, minimum_duration_s, run
from fishdrake.species import SPECIES_NAMES, get_species
from fishdrake.station import drag_panels, tail_design_from
from fishdrake.tail_model import link_name


@pytest.mark.parametrize("species", SPECIES_NAMES)
def test_shipped_calibrations_are_the_current_models(species):
    """The shipped calibration table is the current model's: each species run with its own
    fit (``calibration: per_species``) gives its measured mean to 1 % (fitted, by
    construction: this checks the table, not the physics), and its default run (the joint
    fit) the mean the table records for it, to 1 %."""
    from fishdrake.calibration_table import load_table

    own = run(load_scenario(scenario_name=species, scenario_text="{duration_s: 20, hydro: {calibration: per_species}}"))
    assert own.summary.virtual_mass_source == "per-species fit"
    assert own.summary.mean_thrust_n * 1e3 == pytest.approx(get_species(species).reference.mean_thrust_mN, rel=0.01)
    joint = run(load_scenario(scenario_name=species, scenario_text="{duration_s: 20}")).summary
    assert joint.virtual_mass_source == "joint fit"
    recorded = load_table()[("thesis", "material", 1.2)]["joint_mean_thrust_mN"][species]
    assert joint.mean_thrust_n * 1e3 == pytest.approx(recorded, rel=0.01)


def test_sensed_load_cell_matches_the_filters_closed_form():
    """A sine through the HX711 model: conversion averaging over T_s scales it by
    sin(πfT_s)/(πfT_s), a Butterworth on the samples by |H(e^{j2πf/rate})|; the sampled
    extremes of a long record approach offset ± amplitude × both."""
    f, amplitude, offset = 1.2345, 0.8, 0.03
    t = np.arange(0.0, 200.0, 1e-3)
    force = offset + amplitude * np.sin(2 * np.pi * f * t)
    for sensor in (LoadCellSensor(), LoadCellSensor(sample_rate_hz=80.0),
                   LoadCellSensor(lowpass_hz=0.5), LoadCellSensor(conversion_averaging=False, lowpass_hz=2.0,
                                                                  lowpass_order=3)):
        times, sensed = sense_load_cell(t, force, sensor)
        assert np.all(np.diff(times) == pytest.approx(1 / sensor.sample_rate_hz))
        x = math.pi * f / sensor.sample_rate_hz
        gain = math.sin(x) / x if sensor.conversion_averaging else 1.0
        if sensor.lowpass_hz:
            b, a = butter(sensor.lowpass_order, sensor.lowpass_hz, fs=sensor.sample_rate_hz)
            gain *= abs(freqz(b, a, worN=[f], fs=sensor.sample_rate_hz)[1][0])
        steady = times > 20.0  # past the filter's start-up
        assert sensed[steady].max() == pytest.approx(offset + amplitude * gain, abs=2e-3 * amplitude)
        assert sensed[steady].min() == pytest.approx(offset - amplitude * gain, abs=2e-3 * amplitude)
        assert sensed[steady].mean() == pytest.approx(offset, abs=5e-3 * amplitude)


def test_quantization_and_bad_sensor_settings():
    t = np.arange(0.0, 2.0, 1e-3)
    _, sensed = sense_load_cell(t, np.full_like(t, 0.123456), LoadCellSensor(counts_per_newton=100.0))
    np.testing.assert_allclose(sensed, 0.12)
    for bad, match in (({"sample_rate_hz": 25.0}, "not an HX711 rate; allowed: 10, 80"),
                       ({"lowpass_hz": 6.0}, "below the samples' Nyquist"),
                       ({"counts_per_newton": -1.0}, "counts_per_newton = -1.0")):
        with pytest.raises(ValueError, match=match):
            LoadCellSensor(**bad)
    with pytest.raises(ValueError, match="load_cell.sample_rate_hz = 20"):
        load_scenario(scenario_text="{load_cell: {sample_rate_hz: 20}}")


def test_summary_reports_sensed_figures_speed_swing_and_strouhal():
    result = run(load_scenario(scenario_name="trevally", scenario_text="{duration_s: 12}"))
    s, logs = result.summary, result.logs
    assert s.window_periods == 5 and s.sensor.startswith("HX711 at 10 samples/s")
    # The sensor averages the links' inertial swing: its peaks lie inside the raw ones.
    assert s.min_thrust_n < s.sensed_min_thrust_n < s.sensed_max_thrust_n < s.max_thrust_n
    t = logs.time_s
    last = t >= s.duration_s - 4 / 3 - 1e-9
    assert s.speed_oscillation_m_s == pytest.approx(np.ptp(logs["swim_state"][last, 3]))
    window = t >= s.window_s[0] - 1e-9
    excursion = np.ptp(logs["sim.tip_state"][window, 1])
    assert s.strouhal_number == pytest.approx(0.75 * excursion / s.steady_speed_m_s)


def test_short_window_is_refused_naming_the_minimum_duration():
    scenario = load_scenario(scenario_name="butterfish", scenario_text="{duration_s: 5}")
    needed = minimum_duration_s(scenario)
    assert needed == pytest.approx(1.0 + 5 * 2.0)  # ramp + five 0.5 Hz periods
    with pytest.raises(ValueError, match=r"duration_s = 5 s is too short .* at least 11.00 s"):
        check_window(scenario)
    check_window(dataclasses.replace(scenario, duration_s=needed))
    # The library refuses it as the command does (issue 31), and summarizes it when asked
    # to (window_periods=0), saying how many whole periods it used.
    with pytest.raises(ValueError, match=r"duration_s = 5 s is too short .* at least 11.00 s"):
        run(scenario)
    assert run(scenario, window_periods=0).summary.window_periods == 2


@pytest.mark.parametrize("name", scenario_names())
def test_every_shipped_scenario_runs_to_its_end_finite(name):
    scenario = load_scenario(scenario_name=name)
    period = 1.0 / (scenario.frequency_hz or get_species(scenario.species).drive.frequency_hz[0]
                    if np.ndim(get_species(scenario.species).drive.frequency_hz) else
                    scenario.frequency_hz or get_species(scenario.species).drive.frequency_hz)
    short = dataclasses.replace(scenario, duration_s=scenario.ramp_s + 2 * period)
    result = run(short, window_periods=0)
    for name_, data in result.logs.signals.items():
        assert np.all(np.isfinite(data)), name_
    assert result.logs.time_s[-1] == pytest.approx(short.duration_s, abs=short.log_period_s)


def test_yaw_rate_sweeps_the_tail_through_the_water():
    """A straight tail on a body turning at r: each point p moves at r ẑ × p, so the drag
    is that of a link turning at r about joint 1 (and the tip's lateral speed r·x_tip)."""
    scenario = load_scenario()
    design = tail_design_from(scenario)
    panels = drag_panels(design, scenario.hydro)
    names = [link_name(i) for i in range(design.num_links)]
    args = [(names.index(p.body_name), p.start_m, p.end_m, p.normal_area_m2, p.axial_area_m2, p.normal_cd,
             p.axial_cd) for p in panels]
    r = 0.7
    turning = tail_loads(design.link_lengths_m, [0, 0, 0], [0, 0, 0], (0.0, 0.0), args, 0.5, yaw_rate=r)
    # The same motion seen as joint 1 turning at r with the others locked.
    swinging = tail_loads(design.link_lengths_m, [0, 0, 0], [r, 0, 0], (0.0, 0.0), args, 0.5)
    np.testing.assert_allclose(turning[2], swinging[2], rtol=1e-12)  # per-panel drag
    assert turning[3] == pytest.approx(swinging[3])  # Lighthill thrust


def test_calibration_fits_the_measured_mean_from_first_principles():
    """Started from eq. (21)'s 27.85 kg/m, the fit lands on the shipped trevally per-species
    value and reproduces Table 5.1's 29.8 mN. With the fin's normal force the reactive term alone,
    the links' mean drag is a small part of the mean (it was ~60 % with an eq. 19 bluff
    drag on the fin), so the Lighthill term alone would need within 10 % of the same m."""
    from fishdrake.calibration import calibration_study, fit_virtual_mass

    from fishdrake.station import virtual_mass_from

    scenario = load_scenario(scenario_name="trevally", scenario_text="{hydro: {calibration: eq21}}")
    fit = fit_virtual_mass(scenario)
    assert fit["mean_thrust_n"] == pytest.approx(29.8e-3, rel=2e-3)
    shipped = virtual_mass_from(load_scenario(scenario_name="trevally",
                                              scenario_text="{hydro: {calibration: per_species}}"))
    assert fit["m_kg_m"] == pytest.approx(shipped, rel=5e-3)
    assert fit["m_lighthill_only_kg_m"] == pytest.approx(fit["m_kg_m"], rel=0.1)
    assert abs(fit["drag_and_inertia_n"]) < 0.1 * fit["target_thrust_n"]
    study = calibration_study([load_scenario(scenario_name="boxfish")], drag_coefficients=(0.8, 2.0),
                              derivative_units_s=(), workers=0, progress=False)
    # One joint: no mean link drag by symmetry, so C_D barely moves the boxfish's fit.
    assert study.drag["boxfish"][0.8] == pytest.approx(study.drag["boxfish"][2.0], rel=0.01)
    assert study.fits["boxfish"]["m_kg_m"] == pytest.approx(study.fits["boxfish"]["m_lighthill_only_kg_m"], rel=0.01)
