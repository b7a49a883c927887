"""Every mistake a new user makes ends in one line that names the file, key or flag and
the bad value and says what is allowed: exit status 2, no traceback, nothing simulated.
One table of cases across the commands (issue: "A new user's path")."""

import pytest

from fishdrake.cli import main

GOOD = "trevally:\n  species: trevally\n"

# (case id, command line with {file} for the scenario file, the file's text or None,
#  substrings the message must hold)
CASES = [
    # -- scenario files: structure
    ("missing file", ["simulate", "--scenario", "{dir}/nope.yaml"], None, ["nope.yaml", "there is no scenario file"]),
    ("directory", ["simulate", "--scenario", "{dir}"], None, ["is a directory"]),
    ("not yaml", ["simulate", "--scenario", "{file}"], "trevally: [unclosed\n", ["not valid YAML", "line"]),
    ("children without a name", ["simulate", "--scenario", "{file}"], "a: {species: trevally}\nb: {}\n",
     ["holds the scenarios a, b", "--scenario-name"]),
    ("unknown child", ["simulate", "--scenario", "{file}", "--scenario-name", "mine"], GOOD,
     ["no scenario named 'mine'", "available: trevally"]),
    ("unknown shipped scenario", ["simulate", "--scenario-name", "nope"], None,
     ["no scenario named 'nope'", "trevally_free"]),
    ("unknown species flag", ["simulate", "--species", "salmon"], None, ["'salmon'", "available: trevally"]),
    ("duplicate key", ["simulate", "--scenario", "{file}", "--scenario-name", "t"],
     "t:\n  duration_s: 5\n  duration_s: 6\n", ["'duration_s' appears twice"]),
    ("scenario not a mapping", ["simulate", "--scenario", "{file}", "--scenario-name", "t"], "t: 5\n",
     ["must be a mapping of fields"]),
    # -- scenario files: unknown keys list the allowed ones
    ("misspelled top key", ["simulate", "--scenario", "{file}", "--scenario-name", "t"], "t: {duraton_s: 5}\n",
     ["duraton_s: unknown field", "duration_s", "ramp_s"]),
    ("misspelled hydro key", ["simulate", "--scenario", "{file}", "--scenario-name", "t"],
     "t: {hydro: {link_normal_c: 1}}\n", ["hydro.link_normal_c: unknown field", "link_normal_cd"]),
    ("misspelled tail key", ["simulate", "--scenario", "{file}", "--scenario-name", "t"],
     "t: {tail: {fin_width: 0.1}}\n", ["tail.fin_width: unknown field", "fin_width_m"]),
    ("misspelled servo key", ["simulate", "--scenario", "{file}", "--scenario-name", "t"],
     "t: {servo: {p_gain: [1, 2, 3]}}\n", ["servo.p_gain: unknown field", "p_gains"]),
    ("misspelled swim key", ["simulate", "--scenario", "{file}", "--scenario-name", "t"],
     "t: {swim: {mass: 2}}\n", ["swim.mass: unknown field", "body_mass_kg"]),
    ("misspelled load-cell key", ["simulate", "--scenario", "{file}", "--scenario-name", "t"],
     "t: {load_cell: {rate: 10}}\n", ["load_cell.rate: unknown field", "sample_rate_hz"]),
    ("misspelled driver key", ["simulate", "--scenario", "{file}", "--scenario-name", "t"],
     "t: {driver: !SimulatedTail {step: 0.001}}\n", ["driver.step: unknown field", "time_step_s"]),
    ("driver without a tag", ["simulate", "--scenario", "{file}", "--scenario-name", "t"],
     "t: {driver: {time_step_s: 0.001}}\n", ["driver needs one of the tags", "!SimulatedTail"]),
    ("driver with a wrong tag", ["simulate", "--scenario", "{file}", "--scenario-name", "t"],
     "t: {driver: !Simulated {time_step_s: 0.001}}\n", ["driver needs one of the tags", "!Simulated"]),
    # -- scenario files: types
    ("word for a number", ["simulate", "--scenario", "{file}", "--scenario-name", "t"], "t: {duration_s: five}\n",
     ["duration_s = 'five' must be a number"]),
    ("word in a nested number", ["simulate", "--scenario", "{file}", "--scenario-name", "t"],
     "t: {hydro: {beta: big}}\n", ["hydro.beta = 'big' must be a number"]),
    ("scalar for a list", ["simulate", "--scenario", "{file}", "--scenario-name", "t"],
     "t: {tail: {link_lengths_m: 0.1}}\n", ["tail.link_lengths_m = 0.1 must be a list"]),
    ("word in a list", ["simulate", "--scenario", "{file}", "--scenario-name", "t"],
     "t: {tail: {link_lengths_m: [0.1, x, 0.05]}}\n", ["tail.link_lengths_m[1] = 'x' must be a number"]),
    ("float for an integer gain", ["simulate", "--scenario", "{file}", "--scenario-name", "t"],
     "t: {servo: {p_gains: [800, 800.5, 3000]}}\n", ["servo.p_gains[1] = 800.5 must be an integer"]),
    ("word for a bool", ["simulate", "--scenario", "{file}", "--scenario-name", "t"],
     "t: {hydro: {enable_drag: maybe}}\n", ["hydro.enable_drag = 'maybe' must be true or false"]),
    ("number for a string", ["simulate", "--scenario", "{file}", "--scenario-name", "t"], "t: {species: 3}\n",
     ["species = 3 must be a string"]),
    ("null where not optional", ["simulate", "--scenario", "{file}", "--scenario-name", "t"],
     "t: {ramp_s: null}\n", ["ramp_s = None must be a number"]),
    # -- scenario files: values
    ("nan drag coefficient", ["simulate", "--scenario", "{file}", "--scenario-name", "t"],
     "t: {hydro: {link_normal_cd: .nan}}\n", ["hydro.link_normal_cd = nan must be a finite number"]),
    ("infinite duration", ["simulate", "--scenario", "{file}", "--scenario-name", "t"], "t: {duration_s: .inf}\n",
     ["duration_s = inf must be a finite number"]),
    ("negative drag coefficient", ["simulate", "--scenario", "{file}", "--scenario-name", "t"],
     "t: {hydro: {fin_normal_cd: -1}}\n", ["hydro.fin_normal_cd = -1", "≥ 0"]),
    ("negative fin width", ["simulate", "--scenario", "{file}", "--scenario-name", "t"],
     "t: {tail: {fin_width_m: -0.1}}\n", ["tail.fin_width_m = -0.1", "> 0"]),
    ("fin chord longer than the last link", ["simulate", "--scenario", "{file}", "--scenario-name", "t"],
     "t: {tail: {fin_chord_m: 0.09}}\n", ["tail.fin_chord_m = 0.09", "longer than the last link"]),
    ("links that do not fit", ["simulate", "--scenario", "{file}", "--scenario-name", "t"],
     "t: {tail: {link_lengths_m: [0.2, 0.1, 0.1]}}\n", ["add up to 400.00 mm", "252.54 mm tail"]),
    ("negative link", ["simulate", "--scenario", "{file}", "--scenario-name", "t"],
     "t: {tail: {link_lengths_m: [0.1, -0.05, 0.05]}}\n", ["tail.link_lengths_m[1]", "-0.05"]),
    ("gains for the wrong link count", ["simulate", "--scenario", "{file}", "--scenario-name", "t"],
     "t: {servo: {p_gains: [800, 800]}}\n", ["servo.p_gains has 2 values for 3 links"]),
    ("gain out of the servo's range", ["simulate", "--scenario", "{file}", "--scenario-name", "t"],
     "t: {servo: {p_gains: [800, 800, 20000]}}\n", ["P=20000", "0–16383"]),
    ("amplitude clipped by the joint limit", ["simulate", "--scenario", "{file}", "--scenario-name", "t"],
     "t: {amplitude_scale: 4}\n", ["amplitude_scale = 4", "±90° joint limit", "largest scale"]),
    ("amplitude far past the limit", ["simulate", "--scenario", "{file}", "--scenario-name", "t"],
     "t: {amplitude_scale: 20}\n", ["amplitude_scale = 20", "joint 3"]),
    ("log period longer than the run", ["simulate", "--scenario", "{file}", "--scenario-name", "t"],
     "t: {duration_s: 10, log_period_s: 20}\n", ["log_period_s = 20", "longer than the run"]),
    ("unknown species value", ["simulate", "--scenario", "{file}", "--scenario-name", "t"], "t: {species: tuna}\n",
     ["species = 'tuna'", "trevally, butterfish, boxfish"]),
    ("unknown coupling", ["simulate", "--scenario", "{file}", "--scenario-name", "t"], "t: {coupling: loose}\n",
     ["coupling = 'loose'", "tethered, free"]),
    ("unknown thrust form", ["simulate", "--scenario", "{file}", "--scenario-name", "t"],
     "t: {hydro: {thrust_form: big}}\n", ["hydro.thrust_form = 'big'", "thesis, full_w"]),
    ("unknown trajectory", ["simulate", "--scenario", "{file}", "--scenario-name", "t"], "t: {trajectory: zig}\n",
     ["trajectory = 'zig'", "harmonic, wave"]),
    ("drive with too few amplitudes", ["simulate", "--scenario", "{file}", "--scenario-name", "t"],
     "t: {drive: {amplitudes_deg: [10, 20], phases_deg: [0, 30, 60], frequency_hz: 0.6}}\n",
     ["drive.amplitudes_deg has 2 values for 3 links"]),
    ("drive without a frequency", ["simulate", "--scenario", "{file}", "--scenario-name", "t"],
     "t: {drive: {amplitudes_deg: [10, 20, 30], phases_deg: [0, 30, 60]}}\n", ["drive.frequency_hz = nan", "> 0"]),
    ("drive with a negative amplitude", ["simulate", "--scenario", "{file}", "--scenario-name", "t"],
     "t: {drive: {amplitudes_deg: [10, -20, 30], phases_deg: [0, 30, 60], frequency_hz: 0.6}}\n",
     ["drive.amplitudes_deg[1] = -20", "≥ 0"]),
    ("drive on the wave trajectory", ["simulate", "--scenario", "{file}", "--scenario-name", "t"],
     "t: {trajectory: wave, drive: {amplitudes_deg: [10, 20, 30], phases_deg: [0, 30, 60], frequency_hz: 0.6}}\n",
     ["drive is a harmonic drive", "trajectory: harmonic"]),
    ("misspelled drive key", ["simulate", "--scenario", "{file}", "--scenario-name", "t"],
     "t: {drive: {amplitude_deg: [10, 20, 30]}}\n", ["drive.amplitude_deg: unknown field", "amplitudes_deg"]),
    ("coarse explicit step", ["simulate", "--scenario", "{file}", "--scenario-name", "t"],
     "t: {servo: {pd_in_plant: false}, driver: !SimulatedTail {time_step_s: 0.005}}\n",
     ["driver.time_step_s = 0.005", "use ≤ 0.002 s"]),
    ("not an HX711 rate", ["simulate", "--scenario", "{file}", "--scenario-name", "t"],
     "t: {load_cell: {sample_rate_hz: 25}}\n", ["load_cell.sample_rate_hz = 25", "allowed: 10, 80"]),
    ("low-pass above Nyquist", ["simulate", "--scenario", "{file}", "--scenario-name", "t"],
     "t: {load_cell: {lowpass_hz: 9}}\n", ["load_cell.lowpass_hz = 9", "Nyquist"]),
    ("negative body mass", ["simulate", "--scenario", "{file}", "--scenario-name", "t"],
     "t: {swim: {body_mass_kg: -1}}\n", ["body_mass_kg", "-1"]),
    ("the rig's driver in simulate", ["simulate", "--scenario", "{file}", "--scenario-name", "t"],
     "t: {driver: !HardwareTail {port: /dev/null}}\n", ["!HardwareTail", "hw/run_tail.py"]),
    # -- simulate and table flags
    ("window too short", ["simulate", "--duration", "3"], None, ["duration_s = 3 s is too short", "7.67 s"]),
    ("negative duration", ["simulate", "--duration", "-5"], None, ["duration_s = -5", "> 0"]),
    ("word for the duration", ["simulate", "--duration", "five"], None, ["--duration", "'five'"]),
    ("negative virtual mass", ["simulate", "--virtual-mass", "-1"], None, ["virtual_mass_kg_m = -1"]),
    ("word for the virtual mass", ["simulate", "--virtual-mass", "lots"], None, ["--virtual-mass", "'lots'"]),
    ("table window too short", ["table", "--duration", "2", "--no-calibration"], None,
     ["duration_s = 2 s is too short"]),
    ("table bad scheduler", ["table", "--scheduler", "nohost", "--duration", "20"], None,
     ["--scheduler 'nohost'", "HOST:PORT"]),
    # -- waves and optimize-links
    ("waves unknown species", ["waves", "--species", "salmon"], None, ["unknown species 'salmon'", "trevally"]),
    ("waves word in the links", ["waves", "--links", "100,abc"], None, ["link 2 is 'abc'", "mm"]),
    ("waves links that do not fit", ["waves", "--links", "200,100,100"], None, ["400.00 mm", "252.54 mm"]),
    ("waves unknown base", ["waves", "--base", "floating"], None, ["floating"]),
    ("optimize zero links", ["optimize-links", "--n-links", "0"], None, ["--n-links", "got 0"]),
    ("optimize a count in --links", ["optimize-links", "--links", "3"], None,
     ["--links 3", "link lengths in mm", "--n-links"]),
    ("optimize unknown species", ["optimize-links", "--species", "salmon"], None, ["'salmon'"]),
    # -- sweeps and studies
    ("sweep unknown field", ["sweep", "--param", "nope=1", "--quiet"], None, ["'nope'", "allowed: species"]),
    ("sweep word for a number", ["sweep", "--param", "frequency_hz=abc", "--quiet"], None,
     ["frequency_hz = 'abc'", "a number"]),
    ("sweep bad range", ["sweep", "--param", "frequency_hz=0.2:0.8:x", "--quiet"], None,
     ["START:STOP:COUNT must be numbers"]),
    ("sweep negative frequency", ["sweep", "--param", "frequency_hz=-1", "--quiet", "--duration", "2"], None,
     ["frequency_hz = -1.0", "> 0"]),
    ("sweep unknown species", ["sweep", "--species", "salmon", "--param", "frequency_hz=0.5", "--quiet"], None,
     ["'salmon'", "available"]),
    ("sweep bad scheduler", ["sweep", "--scheduler", "nohost", "--param", "frequency_hz=0.5", "--quiet"], None,
     ["--scheduler 'nohost'"]),
    ("study reversed link counts", ["study", "links", "--n-links", "9:3"], None, ["--n-links '9:3'", "LOW ≤ HIGH"]),
    ("study --links is lengths", ["study", "links", "--links", "2:6"], None,
     ["--links is link lengths in mm", "--n-links"]),
    ("study bad frequency factors", ["study", "links", "--frequency-factors", "2:4"], None,
     ["--frequency-factors '2:4'", "0 < LOW ≤ 1 ≤ HIGH"]),
    ("analyze a missing folder", ["analyze", "{dir}/no_run"], None, ["no_run is not a folder"]),
]


@pytest.mark.parametrize("case, argv, text, expected", CASES, ids=[c[0] for c in CASES])
def test_bad_input_gets_one_clear_line(case, argv, text, expected, tmp_path, capsys, monkeypatch):
    monkeypatch.chdir(tmp_path)  # nothing may be written; if it were, it lands here
    scenario = tmp_path / "scenario.yaml"
    if text is not None:
        scenario.write_text(text)
    args = [a.replace("{file}", str(scenario)).replace("{dir}", str(tmp_path)) for a in argv]
    try:
        code = main(args)
    except SystemExit as exit_:  # argparse's own errors
        code = exit_.code
    err = capsys.readouterr().err
    assert code == 2, err
    assert "Traceback" not in err
    message = err.strip().splitlines()[-1]
    for part in expected:
        assert part in message, f"{part!r} not in {message!r}"
    assert not (tmp_path / "runs").exists()  # refused before any work


def test_the_table_holds_at_least_sixty_cases():
    assert len(CASES) >= 60
