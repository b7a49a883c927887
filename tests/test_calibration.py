"""The joint calibration of the reactive force's added-mass coefficient and the prediction
band built on it (fishdrake.calibration, calibration_table, prediction_band)."""

import dataclasses

import numpy as np
import pytest

from fishdrake import calibration
from fishdrake.calibration_table import coefficient_for, eq21_mass_per_coefficient, load_table, model_of
from fishdrake.prediction_band import band_variants, prediction_band
from fishdrake.scenario import calibration_label, load_scenario
from fishdrake.species import SPECIES_NAMES, get_species


def test_joint_loss_weighs_a_miss_by_its_ratio():
    """ln² loss: a factor 2 over costs what a factor 2 under does; a 6 mN species weighs what a
    30 mN one does; T ≤ 0 costs as a thousandfold miss."""
    assert calibration.joint_loss([2.0], [1.0]) == pytest.approx(calibration.joint_loss([0.5], [1.0]))
    assert calibration.joint_loss([12e-3, 60e-3], [6e-3, 30e-3]) == pytest.approx(2 * np.log(2) ** 2)
    assert calibration.joint_loss([-1.0], [1.0]) == pytest.approx(np.log(1e-3) ** 2)


def test_joint_fit_of_proportional_thrusts_is_the_geometric_mean(monkeypatch):
    """With T_i(m) = a_i·m (no drag), Σ ln²(a_i m / M_i) is least at ln m = mean ln(M_i/a_i):
    the geometric mean of the per-species fits, by hand. The fit reaches it through its
    linearize-and-minimise loop."""
    slopes = {"trevally": 0.124, "butterfish": 0.0765, "boxfish": 0.00163}

    def linear(scenario, m):
        a = slopes[scenario.species]
        return a * m, a, 0.0

    monkeypatch.setattr(calibration, "_mean_thrust_linearized", linear)
    scenarios = [load_scenario(scenario_name=s) for s in SPECIES_NAMES]
    fit = calibration.fit_joint_virtual_mass(scenarios, start_m=1.0)
    own = [get_species(s).reference.mean_thrust_mN * 1e-3 / slopes[s] for s in SPECIES_NAMES]
    assert fit["m_kg_m"] == pytest.approx(np.exp(np.mean(np.log(own))), rel=1e-6)
    # Its residuals are the per-species fits' ratios to it, and they multiply to one.
    assert np.prod(1 + np.array(fit["residual_percent"]) / 100) == pytest.approx(1.0, rel=1e-6)


def test_joint_fit_with_a_drag_offset_matches_a_direct_minimisation(monkeypatch):
    """T_i(m) = a_i·m + D_i (drag of either sign): the loop's m is the minimiser of the loss
    found by a dense grid search (an independent route)."""
    lines = {"trevally": (0.124, 0.9e-3), "butterfish": (0.0765, -1.8e-3), "boxfish": (0.00163, 0.0)}

    def linear(scenario, m):
        a, d = lines[scenario.species]
        return a * m + d, a, d

    monkeypatch.setattr(calibration, "_mean_thrust_linearized", linear)
    scenarios = [load_scenario(scenario_name=s) for s in SPECIES_NAMES]
    fit = calibration.fit_joint_virtual_mass(scenarios)
    targets = [get_species(s).reference.mean_thrust_mN * 1e-3 for s in SPECIES_NAMES]
    grid = np.exp(np.linspace(np.log(0.01), np.log(10.0), 200001))
    losses = [calibration.joint_loss([lines[s][0] * m + lines[s][1] for s in SPECIES_NAMES], targets) for m in grid[::50]]
    best = grid[::50][int(np.argmin(losses))]
    assert fit["m_kg_m"] == pytest.approx(best, rel=2e-3)


def test_the_shipped_joint_fit_is_the_current_models():
    """Refitting the shipped model (thesis form, material reading, C_D 1.2) with today's code
    gives the shipped table's coefficients: the table is not stale (rerun
    `python -m fishdrake.calibration` after a model change). Also the per-species fits,
    each reproducing its species' measured mean by construction."""
    model = ("thesis", "material", 1.2)
    entry, per_species, joint = calibration.calibrate_model(model)
    shipped = load_table()[model]
    assert entry["joint"] == pytest.approx(shipped["joint"], rel=2e-3)
    for species in SPECIES_NAMES:
        assert entry["per_species"][species] == pytest.approx(shipped["per_species"][species], rel=2e-3)
        assert entry["joint_residual_percent"][species] == pytest.approx(shipped["joint_residual_percent"][species],
                                                                         abs=0.5)
        assert per_species[species]["mean_thrust_n"] == pytest.approx(per_species[species]["target_thrust_n"],
                                                                      rel=2e-3)
    # No single coefficient fits the three: the joint fit misses every species by > 50 %.
    assert all(abs(r) > 50 for r in entry["joint_residual_percent"].values())


def test_m_scales_with_the_fins_geometry():
    """m = C_m·πρb²/4: a fin 1.5× as wide has 2.25× the virtual mass under the same joint C_m."""
    from fishdrake.station import virtual_mass_from

    base = load_scenario(scenario_name="trevally")
    wide = dataclasses.replace(base, tail=dataclasses.replace(base.tail, fin_width_m=base.tail.fin_width_m * 1.5))
    assert virtual_mass_from(wide) == pytest.approx(2.25 * virtual_mass_from(base), rel=1e-12)
    coefficient, note = coefficient_for(base.hydro, "trevally")
    assert note == ""
    assert virtual_mass_from(base) == pytest.approx(coefficient * eq21_mass_per_coefficient(0.1886, 997.0))


def test_a_model_the_table_lacks_takes_the_shipped_cd_fit_and_says_so():
    base = load_scenario(scenario_name="trevally")
    hydro = dataclasses.replace(base.hydro, link_normal_cd=1.4)
    coefficient, note = coefficient_for(hydro, "trevally")
    assert coefficient == load_table()[model_of(base.hydro)]["joint"]
    assert "not refitted for 1.4" in note


def test_calibration_labels():
    """The shipped species scenario is a datum of the joint fit, its per-species twin is
    fitted, another drive or a set m is a prediction."""
    assert calibration_label(load_scenario(scenario_name="boxfish")) == "joint fit"
    assert calibration_label(load_scenario(scenario_name="boxfish", scenario_text="{hydro: {calibration: per_species}}")) \
        == "fitted per species"
    assert calibration_label(load_scenario(scenario_name="boxfish", scenario_text="{amplitude_scale: 0.5}")) == ""
    assert calibration_label(load_scenario(scenario_name="trevally_free")) == ""
    assert calibration_label(load_scenario(scenario_name="trevally", scenario_text="{hydro: {calibration: eq21}}")) == ""


def test_band_variants_per_scenario():
    """A calibrated run varies its calibration (the three species' fits and eq. 21) and four
    model choices; a run with m set varies only the model; a lateral free run the body too."""
    sources = [v.source for v in band_variants(load_scenario(scenario_name="trevally"))]
    assert len(sources) == 8 and sum("own fit" in s for s in sources) == 3
    fixed = load_scenario(scenario_name="trevally", scenario_text="{hydro: {virtual_mass_kg_m: 0.3}}")
    assert [v.kind for v in band_variants(fixed)] == ["model"] * 4
    lateral = load_scenario(scenario_name="trevally_free", scenario_text="{swim: {lateral_dynamics: true}}")
    assert sum(v.kind == "body" for v in band_variants(lateral)) == 8


def test_the_tethered_band_holds_the_run_and_its_species_fit():
    """The band of the shipped trevally run: the run's own figures inside it, and its low
    end of the mean thrust the trevally's own fit, which reproduces Table 5.1's 29.8 mN (the
    per-species fit the band runs is the fit itself, not a new prediction)."""
    from fishdrake.simulate import run

    scenario = load_scenario(scenario_name="trevally")
    central = run(scenario).summary
    band = prediction_band(scenario, central)
    assert not band["failed"]
    for q in ("mean_thrust_n", "steady_speed_m_s", "strouhal_number"):
        low, high = band[q]
        assert low <= getattr(central, q) <= high
        c_low, c_high = band["calibrated"][q]
        assert low <= c_low <= c_high <= high
    own = next(v for v in band["variants"] if v["source"].startswith("trevally's own fit"))
    assert own["mean_thrust_n"] == pytest.approx(29.8e-3, rel=3e-3)
    assert band["mean_thrust_n"][0] == pytest.approx(own["mean_thrust_n"], rel=1e-12)
    # eq. (21)'s first-principles m is the high end, ~100× the fits.
    assert band["mean_thrust_n"][1] > 20 * central.mean_thrust_n


def test_a_sweep_point_carries_its_band(tmp_path):
    """``run_sweep(band=True)``: each point's record holds its band around its own figures,
    and the table shows it; a point stored without a band is not reused for a band sweep."""
    from fishdrake.sweep import parse_parameter, run_sweep, sweep_table

    base = load_scenario(scenario_name="boxfish", scenario_text="{duration_s: 12.0}")
    parameters = [parse_parameter("amplitude_scale=0.8")]
    plain = run_sweep(base, parameters, tmp_path / "results.jsonl", workers=0, progress=False)
    assert "mean_thrust_n_band_low" not in plain.records[0]["result"]
    banded = run_sweep(base, parameters, tmp_path / "results.jsonl", workers=0, progress=False, band=True)
    assert banded.skipped == 0
    result = banded.records[0]["result"]
    for q in ("mean_thrust_n", "steady_speed_m_s"):
        assert result[f"{q}_band_low"] <= result[q] <= result[f"{q}_band_high"]
    assert result["mean_thrust_n_band_high"] > 10 * result["mean_thrust_n"]  # eq. (21) among the variants
    headers, rows = sweep_table(banded)
    assert headers[-2:] == ["thrust band (mN)", "speed band (cm/s)"] and "–" in rows[0][-2]


def test_a_refit_table_named_by_the_environment_replaces_the_shipped_one(tmp_path, monkeypatch):
    """FISHDRAKE_CALIBRATION_TABLE: every run reads the named table (the m of a scenario scales
    with its C_m), run.json records it, and a missing file is refused naming the variable."""
    import yaml

    from fishdrake import calibration_table
    from fishdrake.provenance import run_record
    from fishdrake.station import virtual_mass_from

    scenario = load_scenario(scenario_name="trevally")
    shipped = virtual_mass_from(scenario)
    data = yaml.safe_load(open(calibration_table.shipped_path()))
    for entry in data["fits"]:
        entry["joint"] = 2.0 * entry["joint"]
    table = tmp_path / "refit.yaml"
    table.write_text(yaml.safe_dump(data))
    monkeypatch.setenv(calibration_table.TABLE_ENV, str(table))
    assert virtual_mass_from(scenario) == pytest.approx(2.0 * shipped, rel=1e-12)
    assert run_record(["x"])["calibration_table"] == str(table)
    monkeypatch.setenv(calibration_table.TABLE_ENV, str(tmp_path / "missing.yaml"))
    with pytest.raises(ValueError, match="FISHDRAKE_CALIBRATION_TABLE.*missing.yaml"):
        virtual_mass_from(scenario)


def test_a_refit_never_rewrites_an_installed_packages_table(tmp_path):
    """From an installed package (no checkout) the refit needs --out; from a checkout it writes
    the shipped table; --out naming a folder is refused."""
    from fishdrake.calibration_table import shipped_path

    with pytest.raises(ValueError, match="not run from a checkout.*--out"):
        calibration.refit_target(None, checkout=None)
    assert str(calibration.refit_target(None, checkout=tmp_path)) == shipped_path()
    assert calibration.refit_target(str(tmp_path / "t.yaml"), checkout=None) == tmp_path / "t.yaml"
    with pytest.raises(ValueError, match="is a folder"):
        calibration.refit_target(str(tmp_path), checkout=None)
