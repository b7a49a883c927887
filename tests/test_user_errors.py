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
    ("study unknown recommendation", ["study", "links", "--recommend", "watts"], None,
     ["--recommend", "'watts'", "speed_per_watt"]),
    ("study --links is lengths", ["study", "links", "--links", "2:6"], None,
     ["--links is link lengths in mm", "--n-links"]),
    ("study bad frequency factors", ["study", "links", "--frequency-factors", "2:4"], None,
     ["--frequency-factors '2:4'", "0 < LOW ≤ 1 ≤ HIGH"]),
    ("analyze a missing folder", ["analyze", "{dir}/no_run"], None, ["no_run is not a folder"]),
    # -- issue 21: scenario files
    ("empty scenario file", ["simulate", "--scenario", "{file}"], "", ["the file is empty", "species: trevally"]),
    ("scenario file of comments only", ["simulate", "--scenario", "{file}"], "# nothing yet\n",
     ["the file is empty"]),
    ("2e0 read as a number", ["simulate", "--scenario", "{file}", "--scenario-name", "t"], "t: {duration_s: 2e0}\n",
     ["duration_s = 2 s is too short", "7.67 s"]),
    ("1e-7 read as a number", ["simulate", "--scenario", "{file}", "--scenario-name", "t"],
     "t: {duration_s: 1e-7}\n", ["log_period_s = 0.01 s is longer than the run"]),
    ("list for a number", ["simulate", "--scenario", "{file}", "--scenario-name", "t"], "t: {duration_s: [1, 2]}\n",
     ["duration_s = [1, 2] must be a number"]),
    ("bool for a number", ["simulate", "--scenario", "{file}", "--scenario-name", "t"], "t: {duration_s: true}\n",
     ["duration_s = True must be a number"]),
    ("mapping for a list", ["simulate", "--scenario", "{file}", "--scenario-name", "t"],
     "t: {servo: {p_gains: {a: 1}}}\n", ["servo.p_gains", "must be a list"]),
    ("word for the drive frequency", ["simulate", "--scenario", "{file}", "--scenario-name", "t"],
     "t: {drive: {amplitudes_deg: [1, 2, 3], phases_deg: [0, 0, 0], frequency_hz: fast}}\n",
     ["drive.frequency_hz = 'fast' must be a number"]),
    ("drive offsets for the wrong link count", ["simulate", "--scenario", "{file}", "--scenario-name", "t"],
     "t: {drive: {amplitudes_deg: [1, 2, 3], phases_deg: [0, 0, 0], frequency_hz: 0.5, offsets_deg: [1, 2]}}\n",
     ["drive.offsets_deg has 2 values for 3 links"]),
    ("nan drive phase", ["simulate", "--scenario", "{file}", "--scenario-name", "t"],
     "t: {drive: {amplitudes_deg: [1, 2, 3], phases_deg: [0, .nan, 0], frequency_hz: 0.5}}\n",
     ["drive.phases_deg[1] = nan must be a finite number"]),
    ("unknown discretization base", ["simulate", "--scenario", "{file}", "--scenario-name", "t"],
     "t: {trajectory: wave, discretization_base: floating}\n", ["discretization_base = 'floating'", "follow"]),
    ("unknown thrust source", ["simulate", "--scenario", "{file}", "--scenario-name", "t"],
     "t: {thrust_source: magic}\n", ["thrust_source = 'magic'", "load_cell, lighthill"]),
    ("unknown controller", ["simulate", "--scenario", "{file}", "--scenario-name", "t"],
     "t: {servo: {controller: bang}}\n", ["servo.controller = 'bang'", "dynamixel, pid"]),
    ("negative ramp", ["simulate", "--scenario", "{file}", "--scenario-name", "t"], "t: {ramp_s: -1}\n",
     ["ramp_s = -1", "≥ 0"]),
    ("zero log period", ["simulate", "--scenario", "{file}", "--scenario-name", "t"], "t: {log_period_s: 0}\n",
     ["log_period_s = 0", "> 0"]),
    ("negative amplitude scale", ["simulate", "--scenario", "{file}", "--scenario-name", "t"],
     "t: {amplitude_scale: -1}\n", ["amplitude_scale = -1", "≥ 0"]),
    ("zero frequency", ["simulate", "--scenario", "{file}", "--scenario-name", "t"], "t: {frequency_hz: 0}\n",
     ["frequency_hz = 0", "> 0"]),
    ("no links", ["simulate", "--scenario", "{file}", "--scenario-name", "t"], "t: {tail: {link_lengths_m: []}}\n",
     ["tail.link_lengths_m is empty", "at least one link"]),
    ("negative added-mass coefficient", ["simulate", "--scenario", "{file}", "--scenario-name", "t"],
     "t: {hydro: {beta: -1}}\n", ["hydro.beta = -1", "> 0"]),
    ("negative virtual mass in the file", ["simulate", "--scenario", "{file}", "--scenario-name", "t"],
     "t: {hydro: {virtual_mass_kg_m: -1}}\n", ["hydro.virtual_mass_kg_m = -1", "≥ 0"]),
    ("zero water density", ["simulate", "--scenario", "{file}", "--scenario-name", "t"],
     "t: {hydro: {water_density_kg_m3: 0}}\n", ["hydro.water_density_kg_m3 = 0", "> 0"]),
    ("coarse implicit step", ["simulate", "--scenario", "{file}", "--scenario-name", "t"],
     "t: {driver: !SimulatedTail {time_step_s: 0.05}}\n", ["driver.time_step_s = 0.05", "use ≤ 0.01 s"]),
    ("zero time step", ["simulate", "--scenario", "{file}", "--scenario-name", "t"],
     "t: {driver: !SimulatedTail {time_step_s: 0}}\n", ["driver.time_step_s = 0", "> 0"]),
    ("low-pass order out of range", ["simulate", "--scenario", "{file}", "--scenario-name", "t"],
     "t: {load_cell: {lowpass_order: 9}}\n", ["load_cell.lowpass_order = 9", "1-8"]),
    ("negative load-cell counts", ["simulate", "--scenario", "{file}", "--scenario-name", "t"],
     "t: {load_cell: {counts_per_newton: -1}}\n", ["load_cell.counts_per_newton = -1", ">= 0"]),
    ("zero link height", ["simulate", "--scenario", "{file}", "--scenario-name", "t"],
     "t: {tail: {link_height_m: 0}}\n", ["tail.link_height_m = 0", "> 0"]),
    ("misspelled top key, one scenario per file", ["simulate", "--scenario", "{file}"], "duraton_s: 5\n",
     ["duraton_s: unknown field", "duration_s"]),
    # -- issue 21: what the servos and the memory allow
    ("a 40 Hz drive", ["simulate", "--scenario", "{file}", "--scenario-name", "t"], "t: {frequency_hz: 40}\n",
     ["joint 3", "171 rad/s", "4.82 rad/s", "no-load speed", "frequency_hz ≤ 1.13 Hz"]),
    ("a 2 Hz drive", ["simulate", "--scenario", "{file}", "--scenario-name", "t"], "t: {frequency_hz: 2}\n",
     ["XM430-W350", "4.82 rad/s", "frequency_hz ≤ 1.13 Hz"]),
    ("amplitude past the servo's speed", ["simulate", "--scenario", "{file}", "--scenario-name", "t"],
     "t: {amplitude_scale: 1.6}\n", ["joint 3", "4.82 rad/s", "amplitude_scale"]),
    ("own drive past the servo's speed", ["simulate", "--scenario", "{file}", "--scenario-name", "t"],
     "t: {drive: {amplitudes_deg: [10, 20, 30], phases_deg: [0, 30, 60], frequency_hz: 5}}\n",
     ["joint 3", "16.4 rad/s", "no-load speed", "frequency_hz ≤ 1.46 Hz"]),
    ("wave drive past the servo's speed", ["simulate", "--scenario", "{file}", "--scenario-name", "t"],
     "t: {trajectory: wave, frequency_hz: 10}\n", ["rad/s at its peak (10 Hz)", "4.82 rad/s"]),
    ("a duration past the memory", ["simulate", "--duration", "1e9"], None,
     ["duration_s = 1e+09 s", "GiB of logs", "RUN_MEMORY_BUDGET_BYTES", "duration_s ≤ 9544 s"]),
    ("a log period past the memory", ["simulate", "--scenario", "{file}", "--scenario-name", "t"],
     "t: {log_period_s: 1e-6}\n", ["GiB of logs at log_period_s = 1e-06 s", "a longer log_period_s"]),
    ("table duration past the memory", ["table", "--duration", "1e9", "--no-calibration"], None, ["GiB of logs"]),
    # -- issue 21: flags that would override one another
    ("first principles with a virtual mass", ["simulate", "--first-principles", "--virtual-mass", "0.5"], None,
     ["--first-principles", "--virtual-mass 0.5", "give one of them"]),
    ("species with a shipped scenario name", ["simulate", "--species", "boxfish", "--scenario-name", "butterfish"],
     None, ["--species boxfish and --scenario-name butterfish", "give one of them"]),
    ("species with a scenario file", ["simulate", "--species", "boxfish", "--scenario", "{file}"], GOOD,
     ["--species boxfish", "leave out --species"]),
    ("nan duration", ["simulate", "--duration", "nan"], None, ["--duration nan must be a finite number"]),
    ("infinite virtual mass", ["simulate", "--virtual-mass", "inf"], None,
     ["--virtual-mass inf must be a finite number"]),
    ("zero duration", ["simulate", "--duration", "0"], None, ["duration_s = 0", "> 0"]),
    # -- issue 21: output paths, checked before the run
    ("--out is a file", ["simulate", "--out", "{file}"], GOOD, ["--out", "is a file, not a folder"]),
    ("--out under a file", ["simulate", "--out", "{file}/sub"], GOOD, ["--out", "cannot write there"]),
    ("--out not permitted", ["simulate", "--out", "/proc/fishdrake-out"], None, ["--out /proc/fishdrake-out",
                                                                               "cannot write there"]),
    ("table --out is a file", ["table", "--no-calibration", "--out", "{file}"], GOOD, ["is a file, not a folder"]),
    ("sweep --out is a file", ["sweep", "--param", "frequency_hz=0.5", "--out", "{file}", "--quiet"], GOOD,
     ["--out", "is a file, not a folder"]),
    ("malformed Meshcat host", ["simulate", "--meshcat", "--meshcat-host", "999.1.1.1"], None,
     ["--meshcat-host '999.1.1.1' is not an IPv4 address"]),
    ("Meshcat host of another machine", ["simulate", "--meshcat", "--meshcat-host", "192.0.2.1"], None,
     ["--meshcat-host '192.0.2.1'", "cannot listen there"]),
    ("waves plot with no figure extension", ["waves", "--plot", "{dir}/w.xyz"], None,
     ["'.xyz' is not a figure format", ".png"]),
    ("waves plot under a file", ["waves", "--plot", "{file}/w.png"], GOOD, ["is a file, not a folder"]),
    ("waves plot is a folder", ["waves", "--plot", "{dir}"], None, ["is a folder; give a file name"]),
    # -- issue 21: waves and optimize-links
    ("waves links in metres", ["waves", "--links", "0.10752,0.07756,0.06746"], None,
     ["link 1 is 0.10752 mm", "46.5 mm", "looks like metres (107.52 mm)", "--min-link 0"]),
    ("waves link shorter than the servo", ["waves", "--links", "30,100,100"], None,
     ["link 1 is 30 mm", "shorter than --min-link 46.5 mm"]),
    ("waves negative link", ["waves", "--links", "100,-5"], None, ["link 2 is -5 mm", "> 0 mm"]),
    ("waves nan link", ["waves", "--links", "100,nan"], None, ["link 2 is nan mm"]),
    ("waves one sample", ["waves", "--samples", "1"], None, ["--samples must be at least 2", "got 1"]),
    ("waves negative minimum link", ["waves", "--min-link", "-1"], None, ["--min-link must be", "-1"]),
    ("optimize negative minimum link", ["optimize-links", "--min-link", "-1"], None, ["--min-link must be", "-1"]),
    ("optimize one sample", ["optimize-links", "--samples", "1"], None, ["--samples must be at least 2"]),
    ("optimize study with a link count", ["optimize-links", "--study", "--n-links", "3"], None,
     ["--n-links 3 does not apply with --study"]),
    ("optimize unknown base", ["optimize-links", "--base", "floating"], None, ["--base must be one of", "floating"]),
    # -- issue 21: sweeps
    ("sweep COUNT of 1e9", ["sweep", "--param", "frequency_hz=0.2:0.8:1e9", "--quiet"], None,
     ["COUNT = 1e9", "MAX_POINTS", "100000"]),
    ("sweep empty value", ["sweep", "--param", "frequency_hz=0.5,,0.7", "--quiet"], None,
     ["value 2 is empty", "V1,V2"]),
    ("sweep durations below the window", ["sweep", "--param", "duration_s=2,3", "--quiet"], None,
     ["the point duration_s = 2", "too short", "at least 7.67 s"]),
    ("sweep README's old 20 s at 0.2 Hz", ["sweep", "--param", "frequency_hz=0.2:0.8:13", "--duration", "20",
                                           "--quiet"], None,
     ["the point frequency_hz = 0.2", "5 whole periods of 5 s", "at least 26.00 s"]),
    ("sweep a 40 Hz point", ["sweep", "--param", "frequency_hz=0.5,40", "--quiet"], None,
     ["the point frequency_hz = 40", "4.82 rad/s"]),
    ("sweep grid past the limit", ["sweep", "--param", "frequency_hz=0.2:0.8:1000", "--param",
                                   "amplitude_scale=0.1:1:1000", "--quiet"], None,
     ["the grid holds 1000000 points", "MAX_POINTS"]),
    ("sweep COUNT of zero", ["sweep", "--param", "frequency_hz=0.2:0.8:0", "--quiet"], None,
     ["COUNT = '0' must be an integer ≥ 1"]),
    ("sweep fractional COUNT", ["sweep", "--param", "frequency_hz=0.2:0.8:2.5", "--quiet"], None,
     ["COUNT = '2.5' must be an integer ≥ 1"]),
    ("sweep nan COUNT", ["sweep", "--param", "frequency_hz=0.2:0.8:nan", "--quiet"], None,
     ["COUNT = 'nan' must be an integer ≥ 1"]),
    ("sweep infinite START", ["sweep", "--param", "frequency_hz=inf:1:3", "--quiet"], None,
     ["START and STOP must be finite"]),
    ("sweep without a parameter", ["sweep", "--quiet"], None, ["give at least one --param"]),
    ("sweep parameter without a value", ["sweep", "--param", "frequency_hz", "--quiet"], None,
     ["use PATH=START:STOP:COUNT"]),
    ("sweep parameter given twice", ["sweep", "--param", "frequency_hz=0.5", "--param", "frequency_hz=0.6",
                                     "--quiet"], None, ["a parameter is given twice"]),
    ("sweep workers and scheduler", ["sweep", "--param", "frequency_hz=0.5", "--workers", "2", "--scheduler",
                                     "127.0.0.1:8786", "--quiet"], None, ["not both"]),
    ("sweep caudal amplitude without the preset", ["sweep", "--param", "caudal_amplitude_deg=10,20", "--quiet"], None,
     ["caudal_amplitude_deg is for the caudal-only drive", "--caudal-only"]),
    ("sweep coarse time step", ["sweep", "--param", "frequency_hz=0.5", "--time-step", "0.05", "--quiet"], None,
     ["driver.time_step_s = 0.05", "use ≤ 0.01 s"]),
    ("sweep negative duration", ["sweep", "--param", "frequency_hz=0.5", "--duration", "-1", "--quiet"], None,
     ["--duration -1", "positive number of seconds"]),
    ("sweep scalar for a list field", ["sweep", "--param", "tail.link_lengths_m=0.1", "--quiet"], None,
     ["tail.link_lengths_m = 0.1: a list is expected"]),
    ("sweep negative minimum periods", ["sweep", "--param", "frequency_hz=0.5", "--min-periods", "-1", "--quiet"],
     None, ["--min-periods -1 must be ≥ 0"]),
    ("table negative workers", ["table", "--workers", "-1"], None, ["workers = -1 must be an integer ≥ 0"]),
    ("table workers and scheduler", ["table", "--workers", "2", "--scheduler", "127.0.0.1:8786"], None,
     ["not both"]),
    ("table scenario file without the species", ["table", "--scenario", "{file}", "--no-calibration"], GOOD,
     ["no scenario named 'butterfish'", "available: trevally"]),
    # -- issue 21: analyze (a run folder written by the case)
    ("analyze missing laser file", ["analyze", "{run}", "--laser", "{dir}/nosuch.csv"], None,
     ["--laser", "nosuch.csv: there is no file"]),
    ("analyze laser that is a folder", ["analyze", "{run}", "--laser", "{dir}"], None, ["is a folder, not file"]),
    ("analyze laser CSV of another signal", ["analyze", "{run}", "--laser", "{file}"],
     "t_s,volts\n" + "".join(f"{k * 0.01:.2f},{5 + __import__('math').sin(2 * 3.14159265 * 3 * k * 0.01):.4f}\n"
                             for k in range(600)),
     ["its signal repeats every 0.3333 s", "drive period 1.818 s", "laser's (time, voltage) export"]),
    ("analyze laser CSV that does not move", ["analyze", "{run}", "--laser", "{file}"],
     "t_s,volts\n" + "".join(f"{k * 0.01:.2f},5.0\n" for k in range(600)), ["do not oscillate"]),
    ("analyze laser CSV without numbers", ["analyze", "{run}", "--laser", "{file}"], "time,volts\nx,y\n",
     ["fewer than two (time, voltage) rows"]),
    ("analyze negative virtual mass", ["analyze", "{run}", "--virtual-mass", "-1", "--no-write"], None,
     ["virtual mass -1", "≥ 0"]),
    ("analyze a folder that is not a run", ["analyze", "{dir}"], None, ["metadata.json is missing"]),
    # -- issue 31: absurd physical inputs (units) are refused with the unit and the bound
    ("virtual mass in g/m", ["simulate", "--virtual-mass", "233.5"], None,
     ["hydro.virtual_mass_kg_m = 233.5 kg/m", "41.8 kg/m at most", "233.5 g/m would be 0.2335 kg/m"]),
    ("virtual mass of 1e9", ["simulate", "--virtual-mass", "1e9"], None,
     ["hydro.virtual_mass_kg_m = 1e+09 kg/m", "41.8 kg/m at most"]),
    ("virtual mass in g/m in the file", ["simulate", "--scenario", "{file}", "--scenario-name", "t"],
     "t: {hydro: {virtual_mass_kg_m: 233.5}}\n", ["[t]: hydro.virtual_mass_kg_m = 233.5 kg/m"]),
    ("body mass in g", ["simulate", "--scenario", "{file}", "--scenario-name", "t"],
     "t: {swim: {body_mass_kg: 1187.6}}\n", ["swim.body_mass_kg = 1187.6 kg", "20 kg", "1.1876 kg"]),
    ("drive amplitudes in radians", ["simulate", "--scenario", "{file}", "--scenario-name", "t"],
     "t: {drive: {amplitudes_deg: [0.17, 0.35, 0.52], phases_deg: [0, 30, 60], frequency_hz: 0.6}}\n",
     ["drive.amplitudes_deg", "below 2°", "0.52 rad would be 29.8°"]),
    ("zero derivative unit", ["simulate", "--scenario", "{file}", "--scenario-name", "t"],
     "t: {servo: {derivative_time_unit_s: 0}}\n", ["servo.derivative_time_unit_s = 0", "1 ms = 0.001 s"]),
    ("derivative unit in ms", ["simulate", "--scenario", "{file}", "--scenario-name", "t"],
     "t: {servo: {derivative_time_unit_s: 1}}\n", ["servo.derivative_time_unit_s = 1", "1e-05…0.1 s"]),
    ("fin width in mm", ["simulate", "--scenario", "{file}", "--scenario-name", "t"],
     "t: {tail: {fin_width_m: 188.6}}\n", ["tail.fin_width_m = 188.6 m", "505 mm fish", "0.1886 m"]),
    ("added-mass coefficient far from unity", ["simulate", "--scenario", "{file}", "--scenario-name", "t"],
     "t: {hydro: {beta: 50}}\n", ["hydro.beta = 50", "close to unity"]),
    ("heading limit in radians", ["study", "links", "--max-heading", "1.3"], None,
     ["--max-heading 1.3°", "1.3 rad would be 74.5°"]),
    ("analyze virtual mass in g/m", ["analyze", "{run}", "--virtual-mass", "233.5", "--no-write"], None,
     ["virtual mass = 233.5 kg/m", "0.2335 kg/m"]),
    ("sweep virtual mass in g/m", ["sweep", "--param", "hydro.virtual_mass_kg_m=0.2,233.5", "--quiet"], None,
     ["hydro.virtual_mass_kg_m = 233.5 kg/m"]),
    # -- issue 31: one way --scenario, --scenario-name and --species resolve
    ("sweep species with a shipped scenario name", ["sweep", "--species", "boxfish", "--scenario-name",
                                                    "trevally_free", "--param", "frequency_hz=0.5", "--quiet"], None,
     ["--species boxfish and --scenario-name trevally_free", "give one of them"]),
    ("sweep species with a scenario file", ["sweep", "--species", "boxfish", "--scenario", "{file}", "--param",
                                            "frequency_hz=0.5", "--quiet"], GOOD, ["--species boxfish", "leave out"]),
    # -- issue 31: conflicts and pointers
    ("table no calibration with the study", ["table", "--no-calibration", "--study"], None,
     ["--study", "--no-calibration", "give one of them"]),
    ("empty --out", ["simulate", "--out", ""], None, ["--out ''", "is empty"]),
    ("sweep empty --out", ["sweep", "--param", "frequency_hz=0.5", "--out", "", "--quiet"], None,
     ["--out ''", "is empty"]),
    ("gains of the 3-link tail on one link", ["simulate", "--scenario", "{file}", "--scenario-name", "t"],
     "t: {tail: {link_lengths_m: [0.2]}}\n",
     ["servo.p_gains has 3 values for 1 links", "Table 3.3's 3 for the 3-link tail", "give one per joint"]),
    ("a rig file as the scenario", ["simulate", "--scenario", "{file}"],
     "port: /dev/ttyUSB0\nbaud: 57600\njoints: []\n", ["this is a rig file", "hw/run_tail.py --rig"]),
    ("study links that cannot fit", ["study", "links", "--n-links", "50"], None,
     ["--n-links 50", "need 2325.0 mm", "at most 5 links fit"]),
]


def _write_run(folder, frequency=0.55, duration=8.0, dt=0.02):
    """A minimal run folder of hw/run_tail.py: θ3 = 20° sin(2πft), a steady 15 mN."""
    import csv
    import json
    import math

    folder.mkdir()
    names = ["joint1", "joint2", "joint3"]
    columns = ["t_s"] + [f"measured_{n}_rad" for n in names] + ["thrust_n"]
    (folder / "metadata.json").write_text(json.dumps({
        "species": "boxfish", "ramp_s": 1.0, "columns": columns, "drive": {"frequency_hz": [frequency] * 3},
        "rig": {"link_lengths_m": [0.10752, 0.07756, 0.06746], "fin_width_m": 0.1886,
                "joints": [{"name": n} for n in names]}}))
    with open(folder / "samples.csv", "w", newline="") as f:
        writer = csv.writer(f)
        writer.writerow(columns)
        for k in range(int(duration / dt)):
            t = k * dt
            writer.writerow([t, 0.0, 0.0, math.radians(20) * math.sin(2 * math.pi * frequency * t), 0.015])


@pytest.mark.parametrize("case, argv, text, expected", CASES, ids=[c[0] for c in CASES])
def test_bad_input_gets_one_clear_line(case, argv, text, expected, tmp_path, capsys, monkeypatch):
    monkeypatch.chdir(tmp_path)  # nothing may be written; if it were, it lands here
    scenario = tmp_path / "scenario.yaml"
    if text is not None:
        scenario.write_text(text)
    if "{run}" in argv:
        _write_run(tmp_path / "run")
    args = [a.replace("{file}", str(scenario)).replace("{dir}", str(tmp_path)).replace("{run}", str(tmp_path / "run"))
            for a in argv]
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


def test_the_table_holds_at_least_a_hundred_and_twenty_cases():
    assert len(CASES) >= 120
    assert len({case[0] for case in CASES}) == len(CASES)  # every case its own id


# ----------------------------------------------------------------------------- Ctrl-C


def _interrupt_after(monkeypatch, seconds):
    """Ctrl-C arrives once a simulator is asked to go past ``seconds`` of simulated time."""
    import fishdrake.simulate as simulate

    class Interrupted(simulate.Simulator):
        def AdvanceTo(self, t):
            if t > seconds:
                super().AdvanceTo(seconds)
                raise KeyboardInterrupt
            return super().AdvanceTo(t)

    monkeypatch.setattr(simulate, "Simulator", Interrupted)


@pytest.mark.parametrize("scenario", [[], ["--scenario-name", "trevally_free"]], ids=["tethered", "free"])
def test_ctrl_c_in_simulate_writes_the_logs_up_to_it_marked_partial(tmp_path, capsys, monkeypatch, scenario):
    """Tethered or free (whose load cell and swim state come from the every-step log), the
    samples up to the interrupt are written."""
    import csv
    import json

    _interrupt_after(monkeypatch, 3.0)
    out = tmp_path / "run"
    code = main(["simulate", *scenario, "--duration", "20", "--full", "--quiet", "--out", str(out)])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 130 and len(err) == 1 and "Traceback" not in err[0]
    assert "interrupted at t = 3.00 s of 20 s" in err[0] and "marked partial" in err[0]
    summary = json.loads((out / "summary.json").read_text())
    assert summary["partial"] is True and summary["simulated_s"] == 3.0
    with open(out / "timeseries.csv") as f:
        rows = list(csv.DictReader(f))
    times = [float(r["time_s"]) for r in rows]
    assert times[0] < 0.01 and 2.9 < times[-1] <= 3.0  # every sample up to the interrupt, none after
    assert "joint3_position_rad" in rows[0] and "thrust_measured_n" in rows[0]
    if scenario:  # the free swimmer's own motion, logged to the interrupt like the rest
        assert "surge_u_m_s" in rows[0] and max(abs(float(r["surge_u_m_s"])) for r in rows) > 0.01


def test_ctrl_c_in_table_writes_the_finished_rows_marked_partial(tmp_path, capsys, monkeypatch):
    import json

    import fishdrake.simulate as simulate

    runs = []
    real_run = simulate.run

    def run_twice_then_interrupt(scenario, **options):
        if len(runs) == 2:
            raise KeyboardInterrupt
        runs.append(scenario.species)
        return real_run(scenario, **options)

    monkeypatch.setattr(simulate, "run", run_twice_then_interrupt)
    out = tmp_path / "table"
    code = main(["table", "--duration", "11", "--no-calibration", "--quiet", "--out", str(out)])
    captured = capsys.readouterr()
    err = captured.err.strip().splitlines()
    assert code == 130 and len(err) == 1
    assert "interrupted after 2 of 3 species (trevally, butterfish)" in err[0]
    table = json.loads((out / "table.json").read_text())
    assert table["partial"] is True and len(table["headers"]) == 3  # the quantity and the two finished species
    assert "trevally" in table["headers"][1] and "butterfish" in table["headers"][2]
    assert "trevally: thesis / ours / diff %" in captured.out  # the finished rows are printed too


# ----------------------------------------------------------------------------- labels


def test_fitted_only_where_the_virtual_mass_was_fitted_for_the_runs_model():
    from fishdrake.scenario import load_scenario, virtual_mass_fit_differences

    for name in ("trevally", "butterfish", "boxfish"):  # the shipped fits, and what leaves them as they are
        assert virtual_mass_fit_differences(load_scenario(scenario_name=name)) == []
        assert virtual_mass_fit_differences(load_scenario(
            scenario_name=name, scenario_text="{duration_s: 20, load_cell: {lowpass_hz: 0.5}}")) == []
        assert virtual_mass_fit_differences(load_scenario(  # the same loads, computed in Python
            scenario_name=name, scenario_text="{hydro: {loads_kernel: python}}")) == []
    assert virtual_mass_fit_differences(load_scenario(scenario_name="trevally_wave")) == ["trajectory differs"]
    assert virtual_mass_fit_differences(load_scenario(scenario_name="trevally_free")) == ["coupling differs"]
    # Another thrust model the shipped table holds is a datum of that model's own joint fit:
    assert virtual_mass_fit_differences(load_scenario(scenario_name="trevally", scenario_text=(
        "{hydro: {thrust_form: large_amplitude}}"))) == []
    given = load_scenario(scenario_name="trevally", scenario_text="{hydro: {virtual_mass_kg_m: 5}}")
    assert virtual_mass_fit_differences(given) == ["m = 5 kg/m is set, not calibrated"]
    untabled = load_scenario(scenario_name="trevally", scenario_text="{hydro: {thrust_form: full_w}}")
    assert virtual_mass_fit_differences(untabled) == ["the shipped calibration has no fit of this model"]
    faster = load_scenario(scenario_name="trevally", scenario_text="{frequency_hz: 0.9}")
    assert virtual_mass_fit_differences(faster) == ["frequency_hz differs"]


def test_a_short_run_labels_its_speed_unsettled_and_a_given_mass_is_not_fitted(tmp_path, capsys):
    # The trevally's own fit (slower, so 20 s leaves its speed still rising), labelled fitted.
    assert main(["simulate", "--duration", "20", "--calibration", "per_species", "--no-band", "--quiet",
                 "--out", str(tmp_path / "a")]) == 0
    out = capsys.readouterr().out
    assert "mean thrust (mN) [fitted per species]" in out
    assert "steady forward speed (cm/s) [unsettled]" in out and "warning: the steady speed is not settled" in out
    assert "only the means are comparable" in out and "lowpass_hz" in out  # the max/min caveat
    assert main(["simulate", "--duration", "60", "--virtual-mass", "5", "--quiet", "--out", str(tmp_path / "b")]) == 0
    out = capsys.readouterr().out
    assert "[joint fit]" not in out and "[fitted" not in out and "[unsettled]" not in out
    assert "m = 5 kg/m is set (hydro.virtual_mass_kg_m), not calibrated" in out


def test_ctrl_c_anywhere_else_is_one_line_and_exit_130(capsys, monkeypatch):
    import fishdrake.commands.kinematics as kinematics

    def interrupted(*args, **kwargs):
        raise KeyboardInterrupt

    monkeypatch.setattr(kinematics, "discretize", interrupted)
    assert main(["waves"]) == 130
    assert capsys.readouterr().err.strip().splitlines() == ["fishdrake waves: interrupted (Ctrl-C)"]


def test_an_output_folder_that_cannot_be_written_is_refused_before_the_run(tmp_path, monkeypatch, capsys):
    """A read-only folder (as root, chmod does not stop writes: the probe's failure is
    what matters, so it is made to fail as a read-only disk fails)."""
    import tempfile

    def read_only(*args, **kwargs):
        raise PermissionError(13, "Permission denied")

    monkeypatch.setattr(tempfile, "NamedTemporaryFile", read_only)
    assert main(["simulate", "--out", str(tmp_path / "ro")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err == [f"fishdrake simulate: error: --out {tmp_path / 'ro'}: cannot write there (Permission denied)"]
    assert not (tmp_path / "ro").exists()  # the folder made for the probe is gone again


def test_ctrl_c_in_the_prediction_band_keeps_the_finished_run(tmp_path, capsys, monkeypatch):
    import json

    import fishdrake.simulate as simulate

    made = []

    class SecondInterrupted(simulate.Simulator):  # the run completes; Ctrl-C in the band's first
        def __init__(self, *args):
            super().__init__(*args)
            made.append(self)

        def AdvanceTo(self, t):
            if len(made) == 2:
                raise KeyboardInterrupt
            return super().AdvanceTo(t)

    monkeypatch.setattr(simulate, "Simulator", SecondInterrupted)
    out = tmp_path / "run"
    assert main(["simulate", "--duration", "20", "--quiet", "--out", str(out)]) == 130
    captured = capsys.readouterr()
    assert captured.err.strip().splitlines() == [
        f"fishdrake simulate: interrupted during the prediction band's runs; the run itself is complete in {out} "
        "(its summary has no band)"]
    assert "mean thrust (mN) [joint fit]" in captured.out  # its summary is printed
    summary = json.loads((out / "summary.json").read_text())
    assert summary["partial"] is False and "prediction_band" not in summary
    assert (out / "timeseries.csv").exists() and (out / "simulate.png").exists()
