"""Issue 31: every way in is checked alike, commands do what they say, a run folder records
what ran, and a signal never loses a run. (The refusals themselves are cases of
tests/test_user_errors.py's table.)"""

import json
import math
import os
import signal
import subprocess

import numpy as np
import pytest

from fishdrake.cli import main
from fishdrake.scenario import load_scenario


# ----------------------------------------------------------------------------- plausibility


def test_the_virtual_mass_bound_is_one_and_a_half_times_eq_21():
    """m = ρπb²/4 (eq. 21, β = 1) for the built 188.6 mm fin is 27.85 kg/m; the bound is 1.5×
    it, and a wider fin raises it with b²."""
    from fishdrake.hydrodynamics import virtual_mass_per_length
    from fishdrake.plausibility import check_virtual_mass, max_virtual_mass_kg_m

    eq21 = float(virtual_mass_per_length(0.1886, 997.0, 1.0))
    assert eq21 == pytest.approx(27.85, abs=0.01)
    assert max_virtual_mass_kg_m() == pytest.approx(1.5 * eq21)
    assert max_virtual_mass_kg_m(0.1) == pytest.approx(1.5 * eq21)  # never below the built fin's
    assert max_virtual_mass_kg_m(2 * 0.1886) == pytest.approx(4 * 1.5 * eq21)
    assert check_virtual_mass(eq21) == eq21  # first principles is accepted (--first-principles)
    for shipped in ("trevally", "butterfish", "boxfish", "trevally_free", "everything"):
        m = load_scenario(scenario_name=shipped).hydro.virtual_mass_kg_m
        assert check_virtual_mass(m) == m
    with pytest.raises(ValueError, match=r"233.5 g/m would be 0.2335 kg/m"):
        check_virtual_mass(233.5)


def test_a_run_with_non_finite_or_absurd_figures_is_a_failure():
    """check_run_outcome on figures of a summary: finite and under 100 N passes; a NaN in a
    logged signal, a NaN speed or a 461 kN load cell (issue 31's g/m run) is RunDiverged."""
    from types import SimpleNamespace

    from fishdrake.plausibility import RunDiverged, check_run_outcome
    from fishdrake.simulate import RunLogs

    good = SimpleNamespace(mean_thrust_n=0.03, max_thrust_n=0.9, min_thrust_n=-0.9, steady_speed_m_s=0.25,
                           virtual_mass_kg_m=0.2335)
    logs = RunLogs(np.array([0.0, 0.01, 0.02]), {"swim_state": np.zeros((3, 6))})
    assert check_run_outcome(good, logs) is good
    logs.signals["swim_state"][2, 3] = np.nan
    with pytest.raises(RunDiverged, match=r"swim_state is not finite from t = 0.020 s"):
        check_run_outcome(good, logs)
    with pytest.raises(RunDiverged, match=r"steady_speed_m_s is nan"):
        check_run_outcome(SimpleNamespace(**dict(vars(good), steady_speed_m_s=math.nan)))
    with pytest.raises(RunDiverged, match=r"reached 4.61e\+05 N"):
        check_run_outcome(SimpleNamespace(**dict(vars(good), max_thrust_n=461e3)))


def test_a_diverging_run_exits_3_with_its_logs_and_no_summary(tmp_path, capsys, monkeypatch):
    """18× eq. (21)'s m (500 kg/m) diverges (2×, 55.7 kg/m, did under the solver's PD; the
    implicit-damping servo of issue 26 carries it to a finite 6.9 N): with the plausibility
    bound lifted to let it in, the run stops as a failure: exit 3, no summary printed,
    summary.json status diverged."""
    import fishdrake.plausibility as plausibility

    monkeypatch.setattr(plausibility, "MAX_VIRTUAL_MASS_FACTOR", 20.0)
    out = tmp_path / "run"
    code = main(["simulate", "--virtual-mass", "500", "--duration", "8", "--quiet", "--no-comparison",
                 "--out", str(out)])
    captured = capsys.readouterr()
    assert code == 3, captured.err
    assert "failed: the run diverged" in captured.err and "Traceback" not in captured.err
    assert "periodic path" not in captured.out and "mean thrust" not in captured.out
    summary = json.loads((out / "summary.json").read_text())
    assert summary["status"] == "diverged" and summary["partial"] is True
    assert (out / "timeseries.csv").exists() and (out / "scenario.yaml").exists()


# ----------------------------------------------------------------------------- the Python API


def test_run_refuses_what_the_command_refuses():
    from fishdrake.simulate import run

    short = load_scenario(scenario_name="trevally", scenario_text="{duration_s: 3}")
    with pytest.raises(ValueError, match=r"duration_s = 3 s is too short .* at least 7.67 s"):
        run(short)
    with pytest.raises(TypeError, match=r"run\(scenario=...\): a fishdrake.scenario.Scenario is expected.*str"):
        run("trevally")
    with pytest.raises(ValueError, match=r"run\(path='fast'\)"):
        run(load_scenario(scenario_name="trevally"), path="fast")
    with pytest.raises(TypeError, match=r"run\(chunk_s=...\): a number is expected, not str"):
        run(load_scenario(scenario_name="trevally"), chunk_s="1")
    fast = load_scenario(scenario_name="trevally", scenario_text="{frequency_hz: 2}")
    with pytest.raises(ValueError, match=r"4.82 rad/s"):
        run(fast)
    import dataclasses

    heavy = dataclasses.replace(short, swim=dataclasses.replace(short.swim, body_mass_kg=1187.6))
    with pytest.raises(ValueError, match=r"swim.body_mass_kg = 1187.6 kg"):
        run(heavy, window_periods=0)  # a scenario built in Python is checked as a loaded one


def test_run_sweep_checks_every_point_as_the_command_does(tmp_path):
    from fishdrake.sweep import parse_parameter, run_sweep

    base = load_scenario(scenario_name="trevally", scenario_text="{duration_s: 3}")
    with pytest.raises(ValueError, match=r"the point frequency_hz = 0.5: duration_s = 3 s is too short"):
        run_sweep(base, [parse_parameter("frequency_hz=0.5")], tmp_path / "r.jsonl", workers=0, progress=False)
    assert not (tmp_path / "r.jsonl").exists()


# ----------------------------------------------------------------------------- one way to resolve


def _sweep_args(*argv):
    from fishdrake.cli import make_parser

    return make_parser().parse_args(["sweep", "--param", "frequency_hz=0.5", *argv])


def test_sweep_scenario_name_without_a_file_is_the_shipped_scenario():
    from fishdrake.commands.studies import sweep_base_scenario

    base = sweep_base_scenario(_sweep_args("--scenario-name", "trevally_free"))
    assert base == load_scenario(scenario_name="trevally_free")  # not the tethered trevally
    assert sweep_base_scenario(_sweep_args()) == load_scenario(scenario_name="trevally")
    assert sweep_base_scenario(_sweep_args("--species", "boxfish")) == load_scenario(scenario_name="boxfish")


def test_a_swept_species_is_that_species_shipped_scenario():
    """--param species=boxfish on the trevally equals --species boxfish (its fitted m), a
    user's own m is kept, and a swept m given beside the species wins."""
    from fishdrake.sweep import grid_scenarios, parse_parameter, set_parameter

    trevally = load_scenario(scenario_name="trevally")
    for name in ("butterfish", "boxfish", "trevally"):
        assert set_parameter(trevally, "species", name) == load_scenario(scenario_name=name)
    own = load_scenario(scenario_name="trevally", scenario_text="{hydro: {virtual_mass_kg_m: 0.5}}")
    assert set_parameter(own, "species", "boxfish").hydro.virtual_mass_kg_m == 0.5
    _, scenarios = grid_scenarios(trevally, [parse_parameter("hydro.virtual_mass_kg_m=0.3"),
                                             parse_parameter("species=trevally,boxfish")])
    assert [s.hydro.virtual_mass_kg_m for s in scenarios] == [0.3, 0.3]
    # Calibrated per species, the swept species brings its own fit.
    from fishdrake.station import virtual_mass_from

    per = "{hydro: {calibration: per_species}}"
    swept = set_parameter(load_scenario(scenario_name="trevally", scenario_text=per), "species", "boxfish")
    assert virtual_mass_from(swept) == virtual_mass_from(load_scenario(scenario_name="boxfish", scenario_text=per))


def test_the_sweep_table_shows_the_virtual_mass_of_each_point():
    from fishdrake.sweep import SweepResult, parse_parameter, point_key, sweep_table

    parameters = [parse_parameter("species=trevally,boxfish")]
    records = [{"key": point_key({"species": s}, "x"), "result": dict(
        virtual_mass_kg_m=m, mean_thrust_n=t, max_thrust_n=0, min_thrust_n=0, mean_lighthill_thrust_n=0,
        steady_speed_m_s=0, speed_from_mean_thrust_m_s=0, max_tracking_error_percent=0)}
               for s, m, t in (("trevally", 0.2335, 0.0298), ("boxfish", 3.972, 0.00646))]
    headers, rows = sweep_table(SweepResult(parameters, "x", records))
    assert headers[1] == "m (kg/m)" and [r[1] for r in rows] == [0.2335, 3.972]
    assert [r[2] for r in rows] == pytest.approx([29.8, 6.46])


# ----------------------------------------------------------------------------- the run folder


def test_the_run_folder_records_the_scenario_the_software_and_every_note(tmp_path, capsys):
    out = tmp_path / "run"
    assert main(["simulate", "--duration", "8", "--quiet", "--no-comparison", "--out", str(out)]) == 0
    printed = capsys.readouterr().out
    ran = load_scenario(str(out / "scenario.yaml"))
    assert ran == load_scenario(scenario_name="trevally", scenario_text="{duration_s: 8}")
    record = json.loads((out / "run.json").read_text())
    from importlib.metadata import version

    assert record["fishdrake"] == version("fishdrake") and record["drake"] == version("drake")
    assert record["command"] == ["fishdrake", "simulate", "--duration", "8", "--quiet", "--no-comparison", "--out",
                                 str(out)]
    from fishdrake.provenance import checkout_root

    root = checkout_root()
    if root is None:
        assert record["checkout"] is None
    else:  # the commit git names for the checkout the package runs from
        head = subprocess.run(["git", "-C", str(root), "rev-parse", "HEAD"], capture_output=True, text=True).stdout
        assert record["checkout"]["commit"] == head.strip()
    summary = json.loads((out / "summary.json").read_text())
    assert len(summary["notes"]) >= 5
    for note in summary["notes"]:
        assert note in printed
    for line in printed.splitlines():
        if line.startswith(("note:", "warning:", "max/min:")):
            assert line in summary["notes"]
    # The screen's figures under the screen's names: sensed extremes, and the raw reaction's.
    assert "max_thrust_n" not in summary and "raw_reaction_max_thrust_n" in summary
    assert summary["sensed_max_thrust_n"] * 1e3 == pytest.approx(
        float(next(line for line in printed.splitlines()
                   if line.startswith("sensed max thrust")).split("not comparable")[1].split()[0]),
        abs=0.006)


def test_version_names_the_commit_of_a_checkout(capsys):
    from fishdrake.provenance import checkout_commit, package_version

    with pytest.raises(SystemExit):
        main(["--version"])
    text = capsys.readouterr().out.strip()
    assert text.startswith(f"fishdrake {package_version()}")
    commit = checkout_commit()
    if commit is not None:
        assert commit["commit"][:12] in text


# ----------------------------------------------------------------------------- signals


def _signal_after(monkeypatch, seconds, signum):
    """The process receives ``signum`` once a simulator is asked to go past ``seconds``."""
    import fishdrake.simulate as simulate

    class Signalled(simulate.Simulator):
        def AdvanceTo(self, t):
            if t > seconds:
                super().AdvanceTo(seconds)
                os.kill(os.getpid(), signum)  # delivered to the handler before the next line
            return super().AdvanceTo(t)

    monkeypatch.setattr(simulate, "Simulator", Signalled)


@pytest.mark.parametrize("signum, status, name", [(signal.SIGTERM, 143, "SIGTERM"), (signal.SIGHUP, 129, "SIGHUP")])
def test_sigterm_keeps_the_partial_run_as_ctrl_c_does(tmp_path, capsys, monkeypatch, signum, status, name):
    _signal_after(monkeypatch, 3.0, signum)
    out = tmp_path / "run"
    code = main(["simulate", "--duration", "20", "--full", "--quiet", "--out", str(out)])
    err = capsys.readouterr().err
    assert code == status and "interrupted at t = 3.00 s of 20 s" in err and "Traceback" not in err
    summary = json.loads((out / "summary.json").read_text())
    assert summary["partial"] is True and summary["reason"] == f"interrupted ({name})"
    assert (out / "timeseries.csv").read_text().count("\n") > 250  # 3 s at 100 Hz
    assert signal.getsignal(signum) == signal.SIG_DFL  # the command's handlers are gone again


def test_a_signal_ignored_on_entry_stays_ignored_as_nohup_asks(tmp_path, capsys, monkeypatch):
    """Under ``nohup`` SIGHUP is ignored: the user asked the run to outlive the terminal, so
    a hangup must not stop it (the command installs no handler for it) and the run ends
    complete, with SIGHUP still ignored afterwards."""
    previous = signal.signal(signal.SIGHUP, signal.SIG_IGN)
    try:
        import fishdrake.simulate as simulate

        sent = []

        class HungUp(simulate.Simulator):
            def AdvanceTo(self, t):
                if t > 3.0 and not sent:
                    super().AdvanceTo(3.0)
                    os.kill(os.getpid(), signal.SIGHUP)  # the terminal hangs up once, at 3 s
                    sent.append(t)
                return super().AdvanceTo(t)

        monkeypatch.setattr(simulate, "Simulator", HungUp)
        out = tmp_path / "run"
        code = main(["simulate", "--duration", "10", "--full", "--quiet", "--out", str(out)])
        err = capsys.readouterr().err
        assert code == 0 and "interrupted" not in err, err
        summary = json.loads((out / "summary.json").read_text())
        assert summary.get("partial") is not True
        assert sent and signal.getsignal(signal.SIGHUP) == signal.SIG_IGN
    finally:
        signal.signal(signal.SIGHUP, previous)


def test_a_second_ctrl_c_while_the_partial_run_is_written_is_ignored(tmp_path, capsys, monkeypatch):
    import fishdrake.simulate as simulate

    _signal_after(monkeypatch, 3.0, signal.SIGINT)
    real_write = simulate.RunLogs.write_csv

    def write_after_another_ctrl_c(self, path):
        os.kill(os.getpid(), signal.SIGINT)  # the impatient second Ctrl-C
        return real_write(self, path)

    monkeypatch.setattr(simulate.RunLogs, "write_csv", write_after_another_ctrl_c)
    out = tmp_path / "run"
    assert main(["simulate", "--duration", "20", "--full", "--quiet", "--out", str(out)]) == 130
    err = capsys.readouterr().err
    assert "SIGINT received while stopping: ignored" in err
    assert json.loads((out / "summary.json").read_text())["partial"] is True
    assert (out / "timeseries.csv").exists()


def test_a_signal_during_drakes_import_is_delivered_after_it(monkeypatch, capsys):
    """Held back while pydrake initialises, then delivered: one line, exit 130."""
    import fishdrake.cli as cli

    real = cli._start_up

    def start_up_with_a_ctrl_c():
        from fishdrake.hardware.shutdown import deferred_signals

        with deferred_signals():  # as _start_up holds them around the import
            os.kill(os.getpid(), signal.SIGINT)  # arrives "inside" the import: held, delivered at the block's end
        real()  # not reached: the delivered Ctrl-C stops the command here

    monkeypatch.setattr(cli, "_start_up", start_up_with_a_ctrl_c)
    assert main(["waves"]) == 130
    assert capsys.readouterr().err.strip().splitlines() == ["fishdrake waves: interrupted (Ctrl-C)"]


# ----------------------------------------------------------------------------- one folder, one run


def test_a_folder_another_run_writes_into_is_refused_naming_it(tmp_path, capsys):
    from fishdrake.report import lock_output_folder

    out = tmp_path / "busy"
    out.mkdir()
    holder = lock_output_folder(out)
    try:
        assert main(["simulate", "--duration", "8", "--quiet", "--out", str(out)]) == 2
        err = capsys.readouterr().err.strip().splitlines()[-1]
        assert f"--out {out}: another fishdrake run is writing into it (PID {os.getpid()}" in err
        assert main(["sweep", "--param", "frequency_hz=0.5", "--quiet", "--out", str(out)]) == 2
        assert "another fishdrake run is writing into it" in capsys.readouterr().err
    finally:
        os.close(holder)
    assert not (out / "summary.json").exists()


def test_the_lock_is_released_when_its_holder_exits(tmp_path):
    """A holder killed with SIGKILL leaves no stale lock (flock dies with the process)."""
    import sys

    out = tmp_path / "run"
    out.mkdir()
    code = ("import sys, time; from fishdrake.report import lock_output_folder; "
            f"lock_output_folder({str(out)!r}); print('held', flush=True); time.sleep(600)")
    holder = subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.PIPE, text=True)
    try:
        assert holder.stdout.readline().strip() == "held"
        from fishdrake.report import lock_output_folder

        with pytest.raises(ValueError, match=rf"PID {holder.pid}"):
            lock_output_folder(out)
    finally:
        holder.kill()
        holder.wait()
    os.close(lock_output_folder(out))


def test_the_default_sweep_folder_is_stamped(tmp_path, monkeypatch):
    import fishdrake.commands.studies as studies

    monkeypatch.chdir(tmp_path)
    seen = []
    monkeypatch.setattr(studies, "_sweep_into", lambda args, executor, base, parameters, scenarios, label, out:
                        seen.append(out) or 0)
    assert main(["sweep", "--param", "frequency_hz=0.5", "--quiet"]) == 0
    import re

    assert re.fullmatch(r"runs/sweep-trevally-frequency_hz-\d{8}-\d{6}", str(seen[0]))


def test_a_home_folder_in_quotes_is_the_home_folder(tmp_path, monkeypatch):
    from fishdrake.report import output_folder

    monkeypatch.setenv("HOME", str(tmp_path))
    with output_folder("~/x") as out:
        assert out == tmp_path / "x"


def test_a_swept_fields_axis_label_has_words_and_its_unit():
    from fishdrake.sweep import axis_label

    assert axis_label("frequency_hz") == "frequency (Hz) [frequency_hz]"
    assert axis_label("hydro.virtual_mass_kg_m") == "hydro virtual mass (kg/m) [hydro.virtual_mass_kg_m]"
    assert axis_label("caudal_amplitude_deg") == "caudal amplitude (°) [caudal_amplitude_deg]"
    assert axis_label("amplitude_scale") == "amplitude scale"


def test_an_installed_packages_missing_rig_file_says_to_give_one(monkeypatch, tmp_path):
    import fishdrake.hardware.rig as rig

    monkeypatch.setattr(rig, "DEFAULT_RIG_FILE", tmp_path / "site-packages" / "hw" / "rig.yaml")
    with pytest.raises(ValueError, match=r"an installed fishdrake has no checkout's hw/ folder: give --rig"):
        rig.load_rig()
