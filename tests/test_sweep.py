"""The sweep runner: grid parsing, resume after an interruption, parallel processes,
and the caudal-only preset of Fig. 5.2."""

import json

import numpy as np
import pytest

from fishdrake.scenario import load_scenario
from fishdrake.station import desired_trajectory
from fishdrake.sweep import (caudal_only_drive, caudal_only_scenario, format_sweep, grid_points,
                             parse_parameter, read_results, run_point, set_parameter)
from fishdrake.sweep import run_sweep as run_any_sweep

SHORT = "{duration_s: 2.0, ramp_s: 0.5, driver: !SimulatedTail {time_step_s: 0.002}}"


def run_sweep(*args, **kwargs):
    """``run_sweep`` of SHORT points (2 s: below the 5 periods a summary needs, which other
    tests check): the window check off."""
    return run_any_sweep(*args, **dict(dict(min_periods=0), **kwargs))


@pytest.fixture(scope="module")
def base():
    return load_scenario(scenario_name="trevally", scenario_text=SHORT)


FREQUENCIES = "frequency_hz=0.5:0.8:4"


class Counter:
    """Counts the points actually simulated (in-process runs)."""

    def __init__(self):
        self.calls = []

    def __call__(self, text):
        self.calls.append(text)
        return run_point(text)


@pytest.fixture(scope="module")
def uninterrupted(base, tmp_path_factory):
    path = tmp_path_factory.mktemp("full") / "results.jsonl"
    counter = Counter()
    result = run_sweep(base, [parse_parameter(FREQUENCIES)], path, workers=0, progress=False,
                       point_function=counter)
    assert len(counter.calls) == 4 and result.complete
    return result


def test_interrupted_sweep_resumes_with_only_the_missing_points(base, uninterrupted, tmp_path):
    path = tmp_path / "results.jsonl"
    parameters = [parse_parameter(FREQUENCIES)]

    class Interrupt(Exception):
        pass

    def crash_after_first(record):
        raise Interrupt  # a crash right after the first point was written

    first = Counter()
    with pytest.raises(Interrupt):
        run_sweep(base, parameters, path, workers=0, progress=False, on_point=crash_after_first,
                  point_function=first)
    assert len(first.calls) == 1 and len(read_results(path)) == 1

    second = Counter()  # a budget of one more point: stops with two still missing
    partial = run_sweep(base, parameters, path, workers=0, progress=False, max_new_points=1, point_function=second)
    assert len(second.calls) == 1 and partial.skipped == 1 and not partial.complete
    assert "—" in format_sweep(partial)

    with open(path, "a") as f:
        f.write('{"base": "cut short by a cr')  # a line the crash left half written

    third = Counter()
    resumed = run_sweep(base, parameters, path, workers=0, progress=False, point_function=third)
    assert len(third.calls) == 2 and resumed.skipped == 2 and resumed.complete
    computed = set(first.calls) | set(second.calls) | set(third.calls)
    assert len(computed) == 4  # every point simulated exactly once over the three calls
    assert format_sweep(resumed) == format_sweep(uninterrupted)

    fourth = Counter()
    again = run_sweep(base, parameters, path, workers=0, progress=False, point_function=fourth)
    assert fourth.calls == [] and again.skipped == 4


def test_parallel_processes_give_the_same_table(base, uninterrupted, tmp_path):
    path = tmp_path / "results.jsonl"
    parameters = [parse_parameter(FREQUENCIES)]
    half = run_sweep(base, parameters, path, workers=2, progress=False, max_new_points=2)
    assert len(half.computed) == 2
    rest = run_sweep(base, parameters, path, workers=2, progress=False)
    assert len(rest.computed) == 2 and rest.skipped == 2
    assert set(half.computed).isdisjoint(rest.computed)
    assert format_sweep(rest) == format_sweep(uninterrupted)
    lines = path.read_text().splitlines()
    assert len(lines) == 4 and all(json.loads(line)["result"]["mean_thrust_n"] > 0 for line in lines)


def test_a_changed_base_scenario_recomputes(base, uninterrupted, tmp_path):
    path = tmp_path / "results.jsonl"
    path.write_text(open(uninterrupted.results_path).read())
    changed = set_parameter(base, "hydro.virtual_mass_kg_m", 1.0)
    counter = Counter()
    result = run_sweep(changed, [parse_parameter("frequency_hz=0.5,0.8")], path, workers=0, progress=False,
                       point_function=counter)
    assert len(counter.calls) == 2 and result.skipped == 0
    assert all(r["result"]["virtual_mass_kg_m"] == 1.0 for r in result.records)
    assert len(read_results(path)) == 6  # the old base's lines stay, under their own key


def test_parameters_parse_and_validate(base):
    assert parse_parameter("frequency_hz=0.2:0.8:13").values[-1] == 0.8
    assert len(parse_parameter("frequency_hz=0.2:0.8:13").values) == 13
    assert parse_parameter("species=trevally,boxfish").values == ["trevally", "boxfish"]
    links = parse_parameter("tail.link_lengths_m=[[0.1, 0.08, 0.07], [0.12, 0.07, 0.06]]")
    assert set_parameter(base, links.path, links.values[1]).tail.link_lengths_m == [0.12, 0.07, 0.06]
    grid = grid_points([parse_parameter("species=trevally,boxfish"), parse_parameter("amplitude_scale=0.5,1")])
    assert grid == [{"species": "trevally", "amplitude_scale": 0.5}, {"species": "trevally", "amplitude_scale": 1},
                    {"species": "boxfish", "amplitude_scale": 0.5}, {"species": "boxfish", "amplitude_scale": 1}]
    assert set_parameter(base, "amplitude_scale", 1).amplitude_scale == 1.0
    with pytest.raises(ValueError, match="'freq'.*allowed: species"):
        parse_parameter("freq=1:2:3")
    with pytest.raises(ValueError, match="'wings' is not a field of hydro; allowed: hydro.enable_thrust"):
        parse_parameter("hydro.wings=1")
    with pytest.raises(ValueError, match="COUNT = '2.5'"):
        parse_parameter("frequency_hz=0.2:0.8:2.5")
    with pytest.raises(ValueError, match="species = 'tuna' is not allowed; choose one of trevally"):
        set_parameter(base, "species", "tuna")
    with pytest.raises(ValueError, match="frequency_hz = 'fast': a number is expected"):
        set_parameter(base, "frequency_hz", "fast")
    with pytest.raises(ValueError, match="workers = -1"):
        run_sweep(base, [parse_parameter("frequency_hz=0.5")], "/nonexistent/x.jsonl", workers=-1)


def test_caudal_only_preset_is_the_fig_5_2_drive(base):
    scenario = caudal_only_scenario(base, amplitude_deg=30.0, frequency_hz=0.55)
    drive, expected = desired_trajectory(scenario), caudal_only_drive(30.0, 0.55)
    t = np.linspace(0.0, 2.0, 50)
    np.testing.assert_allclose(drive.positions(t), expected.positions(t), atol=1e-15)
    np.testing.assert_allclose(np.rad2deg(drive.amplitudes_rad), [0.0, 0.0, 30.0], atol=1e-12)
    swept = set_parameter(scenario, "caudal_amplitude_deg", 10.0)
    np.testing.assert_allclose(np.rad2deg(desired_trajectory(swept).amplitudes_rad), [0.0, 0.0, 10.0], atol=1e-12)
    with pytest.raises(ValueError, match="caudal_amplitude_deg is for the caudal-only drive"):
        set_parameter(base, "caudal_amplitude_deg", 10.0)


def test_sweep_command(tmp_path, capsys):
    from fishdrake.cli import main

    code = main(["sweep", "--caudal-only", "--param", "caudal_amplitude_deg=15,30", "--duration", "10.1",
                 "--time-step", "0.002", "--workers", "0", "--out", str(tmp_path), "--quiet"])
    assert code == 0
    out = capsys.readouterr().out
    assert "caudal-only" in out and "2 points computed" in out
    assert (tmp_path / "sweep.png").exists()
    assert main(["sweep", "--caudal-only", "--param", "caudal_amplitude_deg=15,30", "--duration", "10.1",
                 "--time-step", "0.002", "--workers", "0", "--out", str(tmp_path), "--quiet"]) == 0
    assert "0 points computed" in capsys.readouterr().out


def test_summary_record_follows_the_summary_fields():
    import dataclasses
    import math

    from fishdrake.sweep import RESULT_FIELDS, summary_record

    @dataclasses.dataclass
    class Summary:  # a RunSummary with a field added later and one of the table's missing
        mean_thrust_n: float
        window_s: tuple
        tracking_error_percent: np.ndarray
        new_metric_w: np.float64

    record = summary_record(Summary(0.02, (3.0, 8.0), np.array([np.nan, 1.5, 4.0]), np.float64(0.7)))
    assert record["mean_thrust_n"] == 0.02 and record["new_metric_w"] == 0.7
    assert type(record["new_metric_w"]) is float
    assert (record["window_start_s"], record["window_end_s"]) == (3.0, 8.0) and "window_s" not in record
    assert record["max_tracking_error_percent"] == 4.0
    assert math.isnan(record["tracking_error_percent"][0]) and record["tracking_error_percent"][1:] == [1.5, 4.0]
    assert all(math.isnan(record[name]) for name in RESULT_FIELDS
               if name not in ("mean_thrust_n", "max_tracking_error_percent"))
    json.dumps(record)  # JSON-able as the results file needs


@pytest.mark.parametrize("driver", ["!SimulatedTail {time_step_s: 0.002}", "!HardwareTail {port: /dev/ttyUSB0}"])
@pytest.mark.parametrize("trajectory, drive", [
    ("harmonic", None),
    ("harmonic", "{amplitudes_deg: [5, 10, 20], phases_deg: [0, 45, 90], frequency_hz: 0.8, offsets_deg: [0, 0, 2]}"),
    ("wave", None)])
def test_the_scenario_file_a_sweep_writes_loads_back(driver, trajectory, drive, tmp_path):
    """results.scenario.yaml (``write_run_record``) is the base scenario, and it loads
    back as it was, for every driver, drive and trajectory kind, through the loader
    that `simulate --scenario` and `sweep --scenario` use."""
    from fishdrake.sweep import write_run_record

    text = f"{{trajectory: {trajectory}, driver: {driver}, duration_s: 12.5, amplitude_scale: 0.8"
    text += f", drive: {drive}}}" if drive else "}"
    base = load_scenario(scenario_name="butterfish", scenario_text=text)
    write_run_record(tmp_path / "results.jsonl", base, [parse_parameter("amplitude_scale=0.5,1")])
    written = tmp_path / "results.scenario.yaml"
    assert ("\ndrive:" in written.read_text()) == (drive is not None) and "_tag" not in written.read_text()
    again = load_scenario(str(written))
    assert again == base
    assert type(again.driver) is type(base.driver) and again.drive == base.drive


def test_sweep_title_names_the_swept_durations_and_lists_unsettled_speeds(tmp_path, capsys):
    """duration_s swept: the title says what each point ran for (not the base's 60 s), and
    the trevally's speed, still rising after 8 s and 9 s (3 % per period at 20 s), is
    listed as unsettled."""
    from fishdrake.cli import main

    assert main(["sweep", "--param", "duration_s=8,9", "--workers", "0", "--out", str(tmp_path), "--quiet"]) == 0
    out = capsys.readouterr().out
    assert "sweep of duration_s: trevally, 8–9 s per point" in out and "60 s per point" not in out
    assert "warning: the speed of 2 point(s) is not settled" in out and "duration_s = 8; duration_s = 9" in out
