"""Issue 29's probes of a shared lab machine, one line each: a client without credentials on
the embedded Dask cluster, a lock folder made first by another user, SIGKILLs while
summary.json is rewritten, a second open() of a held servo port, joined and downgraded
load-cell lines, the give-up ceiling, the torque message of a failed start-up, a host
hold-up past the bus watchdog, suspect rows, and oversized YAML.

    sudo python bench/shared_machine.py [PROBE ...]     # against this checkout
    PYTHONPATH=OTHER_CHECKOUT python bench/shared_machine.py   # against another one

Run as root: it plays the second user as uid 65534 (nobody). Everything it makes is under
a temporary folder; network traffic stays on 127.0.0.1."""

import errno
import json
import os
import random
import shutil
import signal
import subprocess
import sys
import tempfile
import time

NOBODY = 65534
HERE = tempfile.mkdtemp(prefix="fishdrake-probes-")
TESTS = os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), "tests")


def p(name, text):
    print(f"[{name}] {text}", flush=True)


def probe_dask():
    from distributed import Client
    from distributed.security import Security
    from fishdrake.executor import Executor
    with Executor(workers=1, dashboard_address="127.0.0.1:0", announce=lambda l: None) as ex:
        ex.map(abs, [-1])
        address = ex._cluster.scheduler_address
        for what, kw in [("no credentials", dict(address=address)),
                         ("plain tcp", dict(address=address.replace("tls://", "tcp://"))),
                         ("other temporary credentials", dict(address=address, security=Security.temporary()))]:
            if address.startswith("tcp://") and what != "no credentials":
                continue
            marker = f"{HERE}/marker"
            if os.path.exists(marker):
                os.unlink(marker)
            try:
                c = Client(kw["address"], security=kw.get("security"), timeout="5s", set_as_default=False)
                c.submit(_write_marker, marker, pure=False).result(timeout=20)
                c.close()
                p("1 dask", f"{address}, client with {what}: CONNECTED, submitted function ran "
                            f"(marker owned by uid {os.stat(marker).st_uid})")
            except Exception as e:
                p("1 dask", f"{address}, client with {what}: refused ({type(e).__name__}: "
                            f"{str(e).splitlines()[0][:90]}); marker written: {os.path.exists(marker)}")
    from fishdrake.executor import parse_scheduler_address
    try:
        parse_scheduler_address("tcp://10.0.0.5:8786")
        p("1 dask", "--scheduler tcp://10.0.0.5:8786 (plain TCP off the loopback): accepted")
    except ValueError as e:
        p("1 dask", f"--scheduler tcp://10.0.0.5:8786: refused: {str(e)[:100]}")


def _write_marker(path):
    with open(path, "w") as f:
        f.write("ran")


def probe_lockdir():
    tmp = f"{HERE}/tmp"
    shutil.rmtree(tmp, ignore_errors=True)
    os.makedirs(tmp)
    os.chmod(tmp, 0o1777)
    folder = f"{tmp}/fishdrake-locks-{os.getuid()}"
    os.mkdir(folder)
    os.chmod(folder, 0o777)
    os.chown(folder, NOBODY, NOBODY)  # the second user made it first
    victim = f"{HERE}/victim.txt"
    with open(victim, "w") as f:
        f.write("the victim's own file")
    os.symlink(victim, f"{folder}/dev_null.lock")
    env = dict(os.environ, TMPDIR=tmp)
    env.pop("FISHDRAKE_LOCK_DIR", None)
    code = ("from fishdrake.hardware.portlock import PortLock\n"
            "try:\n    PortLock('/dev/null', 'servo port').acquire(); print('acquired')\n"
            "except Exception as e:\n    print('refused: ' + str(e)[:150])")
    out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True).stdout.strip()
    p("2 lock folder", f"0777 folder of uid {NOBODY} with a symlink to a victim file: {out}; victim now "
                       f"{open(victim).read()[:40]!r}")


def probe_summary_kill(n=20):
    writer = ("import pathlib, sys\nfrom fishdrake.hardware.run_log import _write_summary\n"
              "folder = pathlib.Path(sys.argv[1]); big = ['x' * 200] * 20000\nprint('ready', flush=True)\nn = 0\n"
              "while True:\n    _write_summary({'n': n, 'pad': big[: 1000 + (n % 2) * 19000]}, folder, 'stamp'); n += 1\n")
    rng = random.Random(29)
    bad = present = 0
    for k in range(n):
        folder = f"{HERE}/kill{k}"
        shutil.rmtree(folder, ignore_errors=True)
        os.makedirs(folder)
        child = subprocess.Popen([sys.executable, "-c", writer, folder], stdout=subprocess.PIPE, text=True)
        child.stdout.readline()
        time.sleep(rng.uniform(0, 0.3))
        child.send_signal(signal.SIGKILL)
        child.wait()
        path = f"{folder}/summary.json"
        if os.path.exists(path):
            present += 1
            try:
                json.load(open(path))
            except ValueError:
                bad += 1
        shutil.rmtree(folder)
    p("3 summary.json", f"{n} SIGKILLs while rewriting it: {present} present, {bad} empty or cut")


def probe_tiocexcl():
    from fishdrake.hardware.device import TailBus
    from fishdrake.hardware.emulator import ServoBusEmulator
    sys.path.insert(0, TESTS)
    from hw_support import make_rig
    os.environ["FISHDRAKE_LOCK_DIR"] = tempfile.mkdtemp()
    with ServoBusEmulator(ids=(1, 2, 3), baud=1_000_000) as emu:
        bus = TailBus.from_rig(make_rig(emu.device_path), log=None).open(torque=True)
        os.chmod(emu.device_path, 0o666)
        pid = os.fork()
        if pid == 0:
            code = 100
            try:
                os.setgroups([])
                os.setgid(NOBODY)
                os.setuid(NOBODY)
                try:
                    fd = os.open(emu.device_path, os.O_RDWR | os.O_NOCTTY | os.O_NONBLOCK)
                    os.write(fd, b"\xff\xff\xfd\x00")
                    os.close(fd)
                    code = 0
                except OSError as e:
                    code = e.errno
            finally:
                os._exit(code)
        _, status = os.waitpid(pid, 0)
        rc = os.waitstatus_to_exitcode(status)
        bus.close()
    p("4 TIOCEXCL", "open() + write of the held servo port by uid 65534: "
                    + ("succeeded" if rc == 0 else f"failed: {errno.errorcode.get(rc, rc)}"))


def probe_loadcell():
    from fishdrake.hardware import loadcell as lc
    rng = random.Random(29)
    reader = lc.LoadCellReader("/dev/null-not-opened", max_jump_counts=2.2e5)  # max_jump_n 1 N at 2.2e5 counts/N
    level = 84000
    reader._take(lc.format_line(0, level).encode(), 0.0)
    joins = accepted = 0
    for _ in range(20000):
        a = lc.format_line(rng.randrange(65536), level + rng.randrange(-3000, 3000))
        b = lc.format_line(rng.randrange(65536), level + rng.randrange(-3000, 3000))
        line = a[:rng.randrange(1, len(a))] + b[rng.randrange(1, len(b)):]
        if lc.parse_sample(line)[0] == "ok":
            continue
        joins += 1
        before = reader.total
        reader._take(line.encode(), 1.0)
        accepted += reader.total > before
        reader._take(lc.format_line(0, level).encode(), 1.0)
    p("5 load cell", f"{joins} random joins of two protocol-2 lines: {accepted} taken as readings "
                     f"({100 * accepted / joins:.2f} %)")
    os.environ["FISHDRAKE_LOCK_DIR"] = tempfile.mkdtemp()
    with lc.LoadCellEmulator(rate_hz=50) as emu:
        with lc.LoadCellReader(emu.device_path) as r:
            monitor = lc.LoadCellMonitor(r, stall_s=None, stall_action="stop")
            r.wait_for_samples(5)
            emu.protocol = 1  # the stream falls back to the old format mid-run
            flagged = faults = rows = 0
            for _ in range(100):
                time.sleep(0.02)
                _, _, flags = monitor.sample(time.monotonic())
                rows += 1
                flagged += bool(flags)
                faults += monitor.pending_fault is not None
            p("5 load cell", f"stream downgraded mid-run: {rows} rows, {flagged} flagged, {faults} fault(s), "
                             f"readings taken after it: {r.counts['old_format']} old-format lines read as readings")


def probe_give_up():
    sys.path.insert(0, TESTS)
    from hw_support import make_rig
    from fishdrake.hardware.rig import give_up_time_s, load_rig, save_rig
    rig = make_rig("/dev/ttyUSB0", reply_timeout_s=0.5, give_up_max_s=15.0)
    save_rig(rig, f"{HERE}/rig15.yaml")
    try:
        load_rig(f"{HERE}/rig15.yaml")
        p("6a give-up", f"give_up_max_s 15 s (frozen bus given up in {give_up_time_s(rig):.2f} s): accepted")
    except ValueError as e:
        p("6a give-up", f"give_up_max_s 15 s: refused: {str(e).split(': ', 1)[1][:90]}")


def probe_startup_message():
    from fishdrake.hardware.device import BusFault, TailBus
    from fishdrake.hardware.emulator import ServoBusEmulator
    sys.path.insert(0, TESTS)
    from hw_support import make_rig
    os.environ["FISHDRAKE_LOCK_DIR"] = tempfile.mkdtemp()
    messages = []
    with ServoBusEmulator(ids=(1, 2, 3), baud=1_000_000) as emu:
        emu.set_silent(2)
        bus = TailBus.from_rig(make_rig(emu.device_path, reply_timeout_s=0.1), log=messages.append)
        try:
            bus.open()
        except BusFault:
            pass
    p("6c start-up", f"servo 2 silent at start-up: {messages[-1][:220]}")


def probe_holdup():
    from fishdrake.hardware import protocol as hp
    from fishdrake.hardware.device import BusFault
    from fishdrake.hardware.emulator import ServoBusEmulator
    sys.path.insert(0, TESTS)
    from hw_support import start_bus
    os.environ["FISHDRAKE_LOCK_DIR"] = tempfile.mkdtemp()
    results = []
    for warm in (4, 5, 6, 7, 8, 9):
        with ServoBusEmulator(ids=(1, 2, 3), baud=1_000_000) as emu:
            bus = start_bus(emu, health_check_every=3, bus_watchdog_s=2.0)
            for _ in range(warm):
                bus.cycle([0, 0, 0])
            time.sleep(3.5)
            before = len(emu.received)
            rows = 0
            try:
                for _ in range(50):
                    rows += 1
                    bus.cycle([0.2, 0.2, 0.2])
                results.append("not noticed in 50 rows")
            except BusFault:
                goals = sum(raw[7] == hp.SYNC_WRITE for raw in list(emu.received)[before:])
                results.append(f"row {rows} ({goals} goal writes first)")
            finally:
                bus.close()
    p("6d hold-up", "3.5 s hold-up past the 2 s watchdog (health_check_every 3, 3 servos), by phase of the "
                    "round robin: noticed on " + "; ".join(results))


def probe_suspect():
    sys.path.insert(0, TESTS)
    from hw_support import make_rig
    from fishdrake.hardware.rig import save_rig
    rig = make_rig("/dev/null-not-used", control_period_s=0.01)
    rig.load_cell.port = ""
    save_rig(rig, f"{HERE}/rig.yaml")
    out = f"{HERE}/runs_suspect"
    shutil.rmtree(out, ignore_errors=True)
    env = dict(os.environ, FISHDRAKE_LOCK_DIR=tempfile.mkdtemp())
    run_tail = os.path.join(os.path.dirname(os.path.dirname(__import__("fishdrake").__file__)), "hw", "run_tail.py")
    subprocess.run([sys.executable, run_tail, "--species", "trevally", "--rig", f"{HERE}/rig.yaml", "--out", out,
                    "--dry-run", "--duration", "20", "--inject", "limp:2@1.2"], capture_output=True, env=env)
    folder = os.path.join(out, os.listdir(out)[0])
    summary = json.load(open(f"{folder}/summary.json"))
    import csv
    rows = list(csv.DictReader(open(f"{folder}/samples.csv", newline="")))
    a, b = summary["faults"]["suspect_rows_t_s"]
    span = [r for r in rows if a < float(r["t_s"]) < b]
    p("6b suspect", f"limp:2 found at t = {b:.2f} s, last verified {a:.2f} s: {len(span)} rows between, "
                    f"{sum('suspect' in r['flags'] for r in span)} flagged suspect")


def probe_yaml():
    with open(f"{HERE}/deep.yaml", "w") as f:
        f.write("species: " + "[" * 100000 + "]" * 100000 + "\n")
    with open(f"{HERE}/bomb.yaml", "w") as f:  # 10**9 values once expanded
        f.write("a: &a [x,x,x,x,x,x,x,x,x,x]\n" + "".join(
            f"{chr(98 + i)}: &{chr(98 + i)} [" + ",".join(["*" + chr(97 + i)] * 10) + "]\n" for i in range(8)))
    with open(f"{HERE}/big.yaml", "w") as f:  # 100 MB
        f.write("species: trevally\nnotes:\n")
        line = "  - " + "x" * 95 + "\n"
        for _ in range(1_000_000):
            f.write(line)
    for name in ("deep", "bomb", "big"):
        start = time.monotonic()
        try:
            r = subprocess.run([sys.executable, "-c",
                                "import sys\nfrom fishdrake.scenario import load_scenario\n"
                                f"load_scenario('{HERE}/{name}.yaml')"], capture_output=True, text=True, timeout=130)
            last = (r.stderr.strip().splitlines() or ["(no error)"])[-1]
            p("7 yaml", f"{name}.yaml: {time.monotonic() - start:.1f} s (a fresh process, imports included): {last[:140]} "
                        f"[stderr lines: {len(r.stderr.splitlines())}]")
        except subprocess.TimeoutExpired:
            p("7 yaml", f"{name}.yaml: still parsing after 130 s")


if __name__ == "__main__":
    which = sys.argv[1:] or ["dask", "lockdir", "summary_kill", "tiocexcl", "loadcell", "give_up", "startup_message",
                             "holdup", "suspect", "yaml"]
    import fishdrake
    p("fishdrake", fishdrake.__file__)
    try:
        for name in which:
            try:
                globals()[f"probe_{name}"]()
            except Exception as e:
                p(name, f"probe error: {type(e).__name__}: {str(e)[:200]}")
    finally:
        shutil.rmtree(HERE, ignore_errors=True)
