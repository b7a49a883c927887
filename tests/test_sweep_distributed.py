"""Sweeps and the link study on Dask: a local cluster of two worker processes, a point that
raises, a worker killed mid-point, Ctrl-C and resume, the results table, and a scheduler
and workers started as separate processes (127.0.0.1 only). Every wait has a generous
bound that only a real hang reaches."""

import csv
import functools
import json
import os
import pathlib
import re
import signal
import subprocess
import sys
import threading
import time

import cloudpickle
import numpy as np
import pytest

from fishdrake.executor import Executor, ResultStore, parse_scheduler_address
from fishdrake.scenario import load_scenario
from fishdrake.study import link_study
from fishdrake.sweep import (base_hash, format_sweep, parse_parameter, read_results, run_point,
                             results_table_paths)
from fishdrake.sweep import run_sweep as run_any_sweep

# The helpers below run on the workers, which cannot import this test module by name.
cloudpickle.register_pickle_by_value(sys.modules[__name__])

SHORT = "{duration_s: 2.0, ramp_s: 0.5, driver: !SimulatedTail {time_step_s: 0.002}}"


def run_sweep(*args, **kwargs):
    """``run_sweep`` of SHORT points (2 s: below the 5 periods a summary needs, which other
    tests check): the window check off."""
    return run_any_sweep(*args, **dict(dict(min_periods=0), **kwargs))
GRID = ("frequency_hz=0.5,0.7", "amplitude_scale=0.6,1.0")
HANG_S = 240.0  # a bound for waits that only a hang reaches


@pytest.fixture(scope="module")
def base():
    return load_scenario(scenario_name="trevally", scenario_text=SHORT)


def grid():
    return [parse_parameter(text) for text in GRID]


@pytest.fixture(scope="module")
def serial(base, tmp_path_factory):
    """The reference: every point in this process, one after the other."""
    result = run_sweep(base, grid(), tmp_path_factory.mktemp("serial") / "results.jsonl", workers=0,
                       progress=False)
    assert result.complete and len(result.computed) == 4
    return result


@pytest.fixture(scope="module")
def cluster():
    with Executor(workers=2, dashboard_address="127.0.0.1:0", announce=lambda line: None) as executor:
        yield executor


def physics(result):
    """The records' results without the wall time (the only field that may differ)."""
    return [{k: v for k, v in r["result"].items() if k != "wall_time_s"} for r in result.records]


def same_floats(a, b):
    return json.dumps(a, sort_keys=True) == json.dumps(b, sort_keys=True)  # NaN-aware, bit for bit


def _pid(item):
    time.sleep(0.3)  # long enough that both workers get an item
    return os.getpid()


def test_two_local_workers_run_the_grid_and_equal_the_serial_run(base, serial, cluster, tmp_path):
    pids = cluster.map(_pid, range(4))
    assert all(o.ok for o in pids)
    assert len({o.result for o in pids}) == 2 and os.getpid() not in {o.result for o in pids}

    result = run_sweep(base, grid(), tmp_path / "results.jsonl", progress=False, executor=cluster)
    assert result.complete and len(result.computed) == 4 and result.skipped == 0
    assert same_floats(physics(result), physics(serial))
    assert format_sweep(result) == format_sweep(serial)


def test_progress_bar_and_dashboard_link(base, tmp_path, capsys):
    lines = []
    with Executor(workers=2, dashboard_address="127.0.0.1:0", announce=lines.append) as executor:
        run_sweep(base, [parse_parameter("frequency_hz=0.5,0.6")], tmp_path / "results.jsonl",
                  executor=executor, progress=True)
        import urllib.request

        with urllib.request.urlopen(executor.client.dashboard_link, timeout=HANG_S) as page:  # 127.0.0.1
            body = page.read()
    # bokeh installed (dask[diagnostics]): the dashboard serves its page, not the 181-byte "install bokeh" note
    assert page.status == 200 and len(body) > 2000 and b"bokeh" in body.lower()
    assert len(lines) == 2 and lines[0] == "Dask: starting a local cluster of 2 worker process(es)…"  # ~2.5 s here
    assert "2 worker" in lines[1] and "dashboard http://127.0.0.1:" in lines[1]
    err = capsys.readouterr().err
    assert re.search(r"sweep: 100%.*2/2 \[\d\d:\d\d<00:00, .*point", err)  # done/total [elapsed<ETA]
    assert "distributed." not in err  # Dask's own logging stays quiet


def _raises_at(frequency_hz, text):
    if f"frequency_hz: {frequency_hz}" in text:
        raise RuntimeError(f"diverged at {frequency_hz} Hz")
    return run_point(text)


def test_a_point_that_raises_is_recorded_and_retried_on_resume(base, serial, cluster, tmp_path):
    path = tmp_path / "results.jsonl"
    result = run_sweep(base, grid(), path, progress=False, executor=cluster,
                       point_function=functools.partial(_raises_at, 0.7))
    assert not result.complete and len(result.computed) == 4
    failed = result.failed
    assert [r["params"]["frequency_hz"] for r in failed] == [0.7, 0.7]
    assert all(r["error"] == "RuntimeError: diverged at 0.7 Hz" for r in failed)
    assert "failed: frequency_hz = 0.7, amplitude_scale = 0.6: RuntimeError: diverged at 0.7 Hz" in format_sweep(result)
    ran = [{k: v for k, v in r["result"].items() if k != "wall_time_s"} for r in result.records[:2]]
    assert same_floats(ran, physics(serial)[:2])  # the 0.5 Hz points ran as usual
    with open(results_table_paths(path)[0]) as f:
        rows = list(csv.DictReader(f))
    assert [row["status"] for row in rows] == ["ok", "ok", "failed", "failed"]
    assert rows[2]["error"] == "RuntimeError: diverged at 0.7 Hz" and rows[2]["mean_thrust_n"] == ""

    again = run_sweep(base, grid(), path, progress=False, executor=cluster)  # the failures only, now fixed
    assert len(again.computed) == 2 and again.skipped == 2 and again.complete
    assert same_floats(physics(again), physics(serial))


def _dies_once(folder, target, text):
    """Stands for a point whose worker process dies: the first attempt at the target
    point says where it runs and waits to be killed; a second attempt runs normally."""
    folder = pathlib.Path(folder)
    if f"frequency_hz: {target}" in text and "amplitude_scale: 1.0" in text:
        try:
            fd = os.open(folder / "first_attempt_pid", os.O_CREAT | os.O_EXCL | os.O_WRONLY)
        except FileExistsError:
            (folder / "second_attempt_pid").write_text(str(os.getpid()))
        else:
            os.write(fd, str(os.getpid()).encode())
            os.close(fd)
            time.sleep(HANG_S)  # the test kills this process well before
            raise RuntimeError("the worker was not killed")
    return run_point(text)


def _wait_for(path, timeout_s=HANG_S):
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if path.exists() and path.read_text():
            return path.read_text()
        time.sleep(0.05)
    raise AssertionError(f"{path} never appeared")


def test_a_worker_killed_mid_point_has_its_point_run_again(base, serial, cluster, tmp_path):
    killed = {}

    def killer():
        try:
            pid = int(_wait_for(tmp_path / "first_attempt_pid"))
            os.kill(pid, signal.SIGKILL)
            killed["pid"] = pid
        except BaseException as error:  # reported by the main thread
            killed["error"] = error

    thread = threading.Thread(target=killer, daemon=True)
    thread.start()
    result = run_sweep(base, grid(), tmp_path / "results.jsonl", progress=False, executor=cluster,
                       point_function=functools.partial(_dies_once, str(tmp_path), 0.5))
    thread.join(HANG_S)
    assert "error" not in killed, killed.get("error")
    second = int((tmp_path / "second_attempt_pid").read_text())
    assert second != killed["pid"]
    assert killed["pid"] not in cluster.client.run(os.getpid).values()  # its nanny replaced it
    assert result.complete and len(result.computed) == 4
    assert same_floats(physics(result), physics(serial))


# SHORT at an eighth of its step: a point takes about 0.45 s here (0.07 s at SHORT's), so the
# three points after the first are far from done when the Ctrl-C that follows the first
# result arrives (at SHORT's step all four once finished before it: the test then cannot
# see an interrupted sweep).
SLOW = SHORT.replace("time_step_s: 0.002", "time_step_s: 0.00025")


def test_ctrl_c_keeps_the_finished_points_and_a_rerun_computes_the_rest(tmp_path):
    base = load_scenario(scenario_name="trevally", scenario_text=SLOW)
    serial = run_sweep(base, grid(), tmp_path / "serial" / "results.jsonl", workers=0, progress=False)
    out = tmp_path / "run"
    command = [sys.executable, "-m", "fishdrake.cli", "sweep", "--scenario", str(base_scenario_file(tmp_path, base)),
               "--param", GRID[0], "--param", GRID[1], "--workers", "1", "--out", str(out), "--quiet",
               "--min-periods", "0"]  # the 2 s base holds no whole period after its ramp: a mechanism test
    env = dict(os.environ, PYTHONPATH=os.pathsep.join(sys.path))
    results = out / "results.jsonl"
    log = tmp_path / "stderr.txt"
    with open(log, "w") as stderr:
        process = subprocess.Popen(command, env=env, stdout=subprocess.DEVNULL, stderr=stderr)
    try:
        deadline = time.monotonic() + HANG_S
        while not (results.exists() and results.read_text().count("\n") >= 1):
            assert process.poll() is None, log.read_text()
            assert time.monotonic() < deadline, "no point finished"
            time.sleep(0.05)
        process.send_signal(signal.SIGINT)  # Ctrl-C, with the other points still to run on the one worker
        process.wait(timeout=HANG_S)
    finally:
        if process.poll() is None:
            process.kill()
            process.wait()
    err = log.read_text()
    assert process.returncode == 130, err
    assert "interrupted" in err and "rerun the same command" in err
    finished = read_results(results)
    assert 1 <= len(finished) < 4
    with open(out / "results.csv") as f:
        rows = list(csv.DictReader(f))
    assert len(rows) == 4 and sum(row["status"] == "ok" for row in rows) == len(finished)
    assert {row["status"] for row in rows} <= {"ok", "missing"}

    from fishdrake.cli import main

    assert main(command[3:]) == 0
    resumed = read_results(results)
    assert set(finished) < set(resumed) and len(resumed) == 4
    for key, record in finished.items():
        assert resumed[key] == record  # the points of the first run were not run again
    assert same_floats([{k: v for k, v in resumed[r["key"]]["result"].items() if k != "wall_time_s"}
                        for r in serial.records], physics(serial))
    with open(out / "results.csv") as f:
        rows = list(csv.DictReader(f))
    assert [float(row["mean_thrust_n"]) for row in rows] == [r["result"]["mean_thrust_n"] for r in serial.records]


def test_results_table_run_record_and_parquet(base, serial):
    path = pathlib.Path(serial.results_path)
    with open(results_table_paths(path)[0]) as f:
        rows = list(csv.DictReader(f))
    assert len(rows) == 4
    columns = list(rows[0])
    assert columns[:3] == ["frequency_hz", "amplitude_scale", "status"]
    for name in ("mean_thrust_n", "max_thrust_n", "mean_lighthill_thrust_n", "steady_speed_m_s",
                 "speed_from_mean_thrust_m_s", "max_tracking_error_percent", "joint3_tracking_error_percent",
                 "joint1_phase_lag_deg", "virtual_mass_kg_m", "wall_time_s", "run_time_s", "error"):
        assert name in columns
    for row, record in zip(rows, serial.records):
        assert float(row["frequency_hz"]) == record["params"]["frequency_hz"]
        assert float(row["mean_thrust_n"]) == record["result"]["mean_thrust_n"]  # repr round-trips
        assert float(row["steady_speed_m_s"]) == record["result"]["steady_speed_m_s"]
    run = json.loads(path.with_name("results.run.json").read_text())
    assert run["grid"] == [{"path": "frequency_hz", "values": [0.5, 0.7]},
                           {"path": "amplitude_scale", "values": [0.6, 1.0]}]
    assert run["versions"]["fishdrake"] not in ("", "not installed") and run["versions"]["dask"]
    stored = load_scenario(path.with_name(run["base_scenario"]))  # as `fishdrake sweep --scenario` loads it
    assert base_hash(stored) == base_hash(base) == run["base_hash"]

    pq = pytest.importorskip("pyarrow.parquet")
    table = pq.read_table(results_table_paths(path)[1]).to_pylist()
    assert [r["mean_thrust_n"] for r in table] == [r["result"]["mean_thrust_n"] for r in serial.records]
    assert table[0]["status"] == "ok" and table[0]["error"] is None


def test_link_study_on_the_cluster_equals_in_process(cluster):
    # Converged solves of the S_sum optimum (what the assertions compare): an iterate cut off at an
    # iteration limit amplifies the last-digit differences below into the sixth digit.
    options = dict(samples=16, pareto_fractions=(), speed_design=False)
    here = link_study(("trevally",), (2, 3), **options)
    there = link_study(("trevally",), (2, 3), executor=cluster, **options)
    assert [(r.species, r.num_links) for r in there] == [("trevally", 2), ("trevally", 3)]
    # Dask's nanny runs BLAS single-threaded in its workers; tests/conftest.py runs this
    # process the same way, so the two solves take the same arithmetic and agree to the last
    # digits (with a multi-threaded BLAS here they ended 3.6e-5 apart in the lengths, inside
    # SNOPT's 1e-4 optimality tolerance on a flat optimum).
    for a, b in zip(here, there):
        np.testing.assert_allclose(b.drivable.lengths_m, a.drivable.lengths_m, rtol=1e-9)
        assert b.drivable.s_sum_m2 == pytest.approx(a.drivable.s_sum_m2, rel=1e-6)
        assert (b.solver_status, b.drivable.feasible) == (a.solver_status, a.drivable.feasible)
        assert a.solver_status == "kSolutionFound"


def test_bad_scheduler_and_worker_arguments_fail_before_any_work(tmp_path, capsys, monkeypatch):
    from fishdrake import executor as executor_module
    from fishdrake.cli import main

    assert parse_scheduler_address("127.0.0.1:8786") == "tcp://127.0.0.1:8786"
    assert parse_scheduler_address("tls://node-3.lab:9000") == "tls://node-3.lab:9000"
    for bad in ("localhost", "http://127.0.0.1:8786", "127.0.0.1:99999", ""):
        with pytest.raises(ValueError, match="is not a Dask scheduler address; use HOST:PORT"):
            parse_scheduler_address(bad)
    args = ["sweep", "--param", "frequency_hz=0.5", "--duration", "11", "--out", str(tmp_path / "x"), "--quiet"]
    assert main(args + ["--scheduler", "nowhere"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err == ["fishdrake sweep: error: --scheduler 'nowhere' is not a Dask scheduler address; use HOST:PORT "
                   "or tcp://HOST:PORT as `dask scheduler` prints it (e.g. tcp://192.168.1.10:8786)"]
    assert main(args + ["--workers", "-1"]) == 2
    assert "--workers -1 must be ≥ 0" in capsys.readouterr().err
    assert main(args + ["--workers", "2", "--scheduler", "127.0.0.1:8786"]) == 2
    assert "not both" in capsys.readouterr().err
    monkeypatch.setattr(executor_module, "CONNECT_TIMEOUT_S", 1.0)
    assert main(args + ["--scheduler", "127.0.0.1:9"]) == 2  # nothing listens on the discard port
    err = capsys.readouterr().err
    assert "--scheduler tcp://127.0.0.1:9: no Dask scheduler answered within 1 s" in err
    assert not any((tmp_path / "x").glob("results.*"))  # nothing was written, nothing ran


def _start(command, env, log):
    with open(log, "w") as f:  # a file, not a pipe nobody reads: Dask's logging can never block on it
        return subprocess.Popen(command, env=env, stdout=subprocess.DEVNULL, stderr=f)


def _stop(processes):
    for process in processes:
        if process.poll() is None:
            process.terminate()
    for process in processes:
        try:
            process.wait(timeout=30)
        except subprocess.TimeoutExpired:
            process.kill()
            process.wait()


def test_sweep_on_a_scheduler_and_workers_started_as_separate_processes(base, serial, tmp_path, capsys):
    from distributed import Client

    from fishdrake.cli import main

    env = dict(os.environ, PYTHONPATH=os.pathsep.join(sys.path))
    scheduler_file = tmp_path / "scheduler.json"
    processes = [_start([sys.executable, "-m", "dask", "scheduler", "--host", "127.0.0.1", "--port", "0",
                         "--no-dashboard", "--scheduler-file", str(scheduler_file)], env, tmp_path / "scheduler.log")]
    try:
        address = json.loads(_wait_for(scheduler_file))["address"]
        assert address.startswith("tcp://127.0.0.1:")
        for n in range(2):  # two "machines", one single-threaded worker process each
            processes.append(_start([sys.executable, "-m", "dask", "worker", address, "--host", "127.0.0.1",
                                     "--nthreads", "1", "--nworkers", "1", "--no-dashboard"], env,
                                    tmp_path / f"worker{n}.log"))
        with Client(address, timeout="60s", set_as_default=False) as client:
            client.wait_for_workers(2, timeout=HANG_S)
        out = tmp_path / "run"
        text = base_scenario_file(tmp_path, base)
        code = main(["sweep", "--scenario", str(text), "--param", GRID[0], "--param", GRID[1], "--scheduler",
                     address, "--out", str(out), "--quiet", "--min-periods", "0"])
        assert code == 0
        captured = capsys.readouterr()
        assert f"on the Dask cluster at {address}" in captured.out
        assert f"Dask: connected to {address}, 2 worker(s)" in captured.err
        by_key = ResultStore(out / "results.jsonl").records()[0]
        assert len(by_key) == 4
        assert same_floats([{k: v for k, v in by_key[r["key"]]["result"].items() if k != "wall_time_s"}
                            for r in serial.records], physics(serial))
    finally:
        _stop(processes[1:] + processes[:1])


def base_scenario_file(folder, base):
    """The base scenario as a YAML file a command can load."""
    from fishdrake.sweep import scenario_file_text

    path = folder / "base.yaml"
    path.write_text(scenario_file_text(base))
    return path


def _slow_square(x):
    import time

    time.sleep(0.3)
    return x * x


def test_a_cluster_that_loses_every_worker_says_so_and_goes_on_when_one_is_back():
    """Every worker retired mid-map: the map announces it (once) instead of waiting
    silently, and finishes once a worker joins again. Driven by the announcements, not
    by a wall-clock margin."""
    lines = []
    with Executor(workers=1, dashboard_address="127.0.0.1:0", announce=lines.append) as executor:
        def on_announce(line):
            lines.append(line)
            if "every worker is gone" in line:
                executor._cluster.scale(1)  # a worker joins again

        executor.announce = on_announce
        scaled = []

        def on_result(i, outcome):
            if not scaled:
                scaled.append(i)
                executor._cluster.scale(0)  # every worker goes after the first item
                executor._cluster.sync(executor._cluster._correct_state)

        outcomes = executor.map(_slow_square, [1, 2, 3], on_result=on_result)
    assert [o.result for o in outcomes] == [1, 4, 9]
    gone = [line for line in lines if "every worker is gone" in line]
    assert len(gone) == 1 and "Ctrl-C stops" in gone[0]
