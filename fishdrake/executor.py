"""The one executor of fishdrake's batches of independent runs: sweep points, link-study
designs, the virtual-mass calibration's runs.

``Executor.map(function, items, keys)`` runs a picklable ``function`` on every item and
returns one ``Outcome`` per item, in the items' order. Where the work runs:

- ``workers=N`` (the default: one per core): an embedded Dask ``LocalCluster`` of N
  worker *processes* with one thread each, started on first use and closed with the
  executor. Drake's Python systems cannot share threads and a diagram cannot cross a
  process boundary, so items are plain data (a scenario's YAML text) and every task
  builds its own diagram in its worker. The cluster listens on 127.0.0.1 only, over TLS
  with credentials made for it alone (``distributed.security.Security.temporary()``: a
  self-signed key and certificate held in this process's memory and handed to its own
  workers), so another local user's client, which has none, is refused: an
  unauthenticated scheduler would run any function submitted to it as the user running
  the batch. (Its dashboard is plain HTTP on 127.0.0.1: readable, not a way in.)
- ``scheduler="tcp://HOST:PORT"``: an existing Dask cluster (``dask scheduler`` plus any
  number of ``dask worker HOST:PORT`` on any machines with fishdrake installed). The
  client takes the user's Dask security configuration (``distributed.comm.tls.*`` and
  ``distributed.comm.require-encryption`` in ``~/.config/dask/``, as ``Security()`` reads
  it): a ``tls://`` address needs its certificates there. A plain-TCP (unauthenticated,
  unencrypted) scheduler off the loopback is refused unless asked for explicitly
  (``allow_plain_tcp=True``, ``--allow-plain-tcp``, or ``FISHDRAKE_ALLOW_PLAIN_TCP=1``),
  since anyone who can reach it can run code on its workers and read what they return;
  one on the loopback is used with a warning.
- ``workers=0``: in this process, one item after the other (debugging, a serial
  reference, functions that do not pickle).

Resilience: an item whose function raises gets an ``Outcome`` with the error text (and a
store line saying so) and the others go on. A worker process that dies mid-item is
replaced by its nanny, and the scheduler runs its items again elsewhere; an item that
kills ``distributed.scheduler.allowed-failures`` + 1 workers in a row is recorded as failed
(``KilledWorker``).

Resuming: with a ``ResultStore`` (a JSON-lines file) every finished item is appended as
one line, flushed and fsync'ed, as it completes; a later ``map`` with the same keys
returns the stored values and runs only the items the file does not hold. Items that
failed are run again (a failure may have been the machine's, not the item's). Values must
then be JSON-able.
"""

import contextlib
import dataclasses
import json
import logging
import numbers
import os
import pathlib
import re
import sys
import threading
import time
import traceback
import uuid
import warnings
from dataclasses import dataclass

#: Seconds to wait for an existing scheduler to answer.
CONNECT_TIMEOUT_S = 10.0

_ADDRESS = re.compile(r"^(?:(?P<scheme>tcp|tls)://)?(?P<host>\[[0-9A-Fa-f:.]+\]|[A-Za-z0-9_.\-]+):(?P<port>\d{1,5})$")


def default_workers():
    """One worker process per core this process may run on."""
    try:
        return max(len(os.sched_getaffinity(0)), 1)
    except AttributeError:  # not on Linux
        return max(os.cpu_count() or 1, 1)


def parse_scheduler_address(text, allow_plain_tcp=None):
    """``HOST:PORT``, ``tcp://HOST:PORT`` or ``tls://HOST:PORT`` → the full address
    (``tcp://`` when no scheme is given); ValueError naming the value otherwise, and for a
    plain-TCP address off the loopback unless ``allow_plain_tcp`` (None: the environment
    variable ``FISHDRAKE_ALLOW_PLAIN_TCP=1``)."""
    value = str(text).strip()
    match = _ADDRESS.match(value)
    if not match or not 1 <= int(match["port"]) <= 65535:
        raise ValueError(f"--scheduler {text!r} is not a Dask scheduler address; use HOST:PORT or "
                         "tcp://HOST:PORT as `dask scheduler` prints it (e.g. tcp://192.168.1.10:8786)")
    address = f"{match['scheme'] or 'tcp'}://{match['host']}:{int(match['port'])}"
    if allow_plain_tcp is None:
        allow_plain_tcp = os.environ.get("FISHDRAKE_ALLOW_PLAIN_TCP", "") == "1"
    if address.startswith("tcp://") and not is_loopback_host(match["host"]) and not allow_plain_tcp:
        raise ValueError(f"--scheduler {address}: a plain-TCP scheduler off this machine is unauthenticated (anyone "
                         "who reaches it can run code on its workers); use tls://HOST:PORT with certificates in your "
                         "Dask configuration (distributed.comm.tls), or ask for plain TCP explicitly with "
                         "--allow-plain-tcp (FISHDRAKE_ALLOW_PLAIN_TCP=1)")
    return address


@contextlib.contextmanager
def plain_tcp_allowed(allow=True):
    """While inside: ``FISHDRAKE_ALLOW_PLAIN_TCP=1`` if ``allow`` (for an executor made deeper
    down, which reads it); the variable is put back as it was on the way out."""
    old = os.environ.get("FISHDRAKE_ALLOW_PLAIN_TCP")
    if allow:
        os.environ["FISHDRAKE_ALLOW_PLAIN_TCP"] = "1"
    try:
        yield
    finally:
        if allow:
            if old is None:
                os.environ.pop("FISHDRAKE_ALLOW_PLAIN_TCP", None)
            else:
                os.environ["FISHDRAKE_ALLOW_PLAIN_TCP"] = old


def is_loopback_host(host):
    """True for ``localhost`` and loopback IP literals (127.0.0.0/8, ::1); a host name is
    not resolved (no network look-up), so any other name counts as off the loopback."""
    import ipaddress

    host = host.strip("[]")
    if host.lower() == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


# One item at a time per process, even on a worker started with several threads: Drake's
# Python systems must not run in parallel threads of one interpreter.
_ONE_ITEM_AT_A_TIME = threading.RLock()  # re-entrant: an item may map items of its own in-process


def _run_alone(function, item):
    """The task a worker runs: ``function(item)`` and the seconds it took there."""
    with _ONE_ITEM_AT_A_TIME:
        start = time.perf_counter()
        result = function(item)
        return result, time.perf_counter() - start


def check_workers(workers):
    """``workers`` if it is None or an integer ≥ 0; else raises ``ValueError`` naming it."""
    if workers is not None and (isinstance(workers, bool) or not isinstance(workers, numbers.Integral)
                                or workers < 0):
        raise ValueError(f"workers = {workers!r} must be an integer ≥ 0 (0: run in this process; "
                         "default: one per core)")
    return workers


# ----------------------------------------------------------------------------- results


@dataclass
class Outcome:
    """One task's outcome: its key, its result or error text, whether it was read back from the
    store, and its wall time where it ran."""
    key: str
    result: object = None  # the function's return value (None when it raised)
    error: str = ""  # "ExceptionType: message" when it raised, "" otherwise
    stored: bool = False  # read back from the store, not computed by this call
    run_time_s: float = float("nan")  # the function's own wall time where it ran (NaN when it raised)
    traceback: str = dataclasses.field(default="", repr=False)  # the remote traceback's tail, when it raised

    @property
    def ok(self):
        return not self.error


def _failed(key, error):
    return Outcome(key, error=_error_text(error), traceback="".join(traceback.format_exception(error))[-4000:])


def _error_text(error):
    text = str(error).strip().splitlines()
    return f"{type(error).__name__}: {text[0] if text else ''}".rstrip(": ")


class ResultStore:
    """A JSON-lines file of finished items: one ``{"key": …, "result": …, "error": …}``
    object per line, with any extra fields the caller adds (a sweep adds the point's
    parameters). A line cut short by a crash is ignored, and the next write starts on a
    fresh line."""

    def __init__(self, path):
        self.path = pathlib.Path(path)
        self._file = None

    def records(self):
        """{key: line} of the items that finished without an error (the last line of a key
        wins), and {key: line} of those whose latest attempt failed."""
        finished, failed = {}, {}
        if not self.path.exists():
            return finished, failed
        with open(self.path) as f:
            for line in f:
                line = line.strip()
                if not line:
                    continue
                try:
                    record = json.loads(line)
                except json.JSONDecodeError:
                    continue  # a line cut short by an interrupted write
                if not isinstance(record, dict) or not isinstance(record.get("key"), str):
                    continue
                key = record["key"]
                if record.get("error"):
                    if key not in finished:
                        failed[key] = record
                else:
                    finished[key] = record
                    failed.pop(key, None)
        return finished, failed

    def __enter__(self):
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._file = open(self.path, "a+")
        self._file.seek(0, os.SEEK_END)
        if self._file.tell() > 0:  # a line a crash left half written must not swallow the next one
            self._file.seek(self._file.tell() - 1)
            if self._file.read(1) != "\n":
                self._file.write("\n")
        return self

    def __exit__(self, *exc):
        self._file.close()
        self._file = None

    def write(self, record):
        """Appends one JSON record and syncs it to disk (a kill after this leaves it readable)."""
        self._file.write(json.dumps(record, sort_keys=True, allow_nan=True) + "\n")
        self._file.flush()
        os.fsync(self._file.fileno())


# ----------------------------------------------------------------------------- executor


def installed_version(package="fishdrake"):
    """The installed version of ``package`` (None if it is not installed). Run on each
    worker of an existing cluster to check it can run fishdrake's tasks."""
    from importlib.metadata import PackageNotFoundError, version

    try:
        return version(package)
    except PackageNotFoundError:
        return None


@contextlib.contextmanager
def _quiet_dask(enabled):
    """Dask's own logging off while we run (nanny restarts, closed comms at shutdown, a
    task's "Compute Failed"): what matters is reported in fishdrake's results."""
    if not enabled:
        yield
        return
    loggers = [logging.getLogger(name) for name in ("distributed", "tornado", "bokeh")]
    levels = [logger.level for logger in loggers]
    for logger in loggers:
        logger.setLevel(logging.CRITICAL)
    try:
        yield
    finally:
        for logger, level in zip(loggers, levels):
            logger.setLevel(level)


class Executor:
    """Runs batches of independent items in Dask worker processes (see the module
    docstring). A context manager: the embedded cluster, or the connection to an existing
    one, is opened on the first ``map`` that has work and closed on exit.

    ``workers``: local worker processes (default one per core; 0 runs in this process).
    ``scheduler``: the address of an existing Dask scheduler instead (``workers`` must
    then be left out). ``dashboard_address``: where the local cluster serves its dashboard
    (default 127.0.0.1:8787, this machine only, or the next free port; ``"127.0.0.1:0"``:
    any free port). ``quiet``: Dask's own logging off. ``announce``: called with one line
    when a cluster is started or connected (the dashboard link), default ``print`` to
    stderr. ``allow_plain_tcp``: use a plain-TCP ``scheduler`` off the loopback (see the
    module docstring; None: ``FISHDRAKE_ALLOW_PLAIN_TCP=1``). The local cluster is always
    TLS with temporary credentials."""

    def __init__(self, workers=None, scheduler=None, *, dashboard_address="127.0.0.1:8787", quiet=True,
                 announce=None, allow_plain_tcp=None):
        check_workers(workers)
        if scheduler is not None and workers is not None:
            raise ValueError("give either workers (a local cluster) or scheduler (an existing one), not both")
        self.scheduler = parse_scheduler_address(scheduler, allow_plain_tcp) if scheduler is not None else None
        self.workers = default_workers() if workers is None and scheduler is None else (
            None if workers is None else int(workers))
        self.dashboard_address = dashboard_address
        self.quiet = quiet
        self.announce = announce if announce is not None else (lambda line: print(line, file=sys.stderr))
        self._cluster = None
        self._client = None
        self._quiet_context = None

    @property
    def in_process(self):
        return self.scheduler is None and self.workers == 0

    def describe(self):
        """Where the items run, as a phrase: "on 2 local Dask worker processes", …"""
        if self.in_process:
            return "in this process"
        if self.scheduler is not None:
            return f"on the Dask cluster at {self.scheduler}"
        return f"on {self.workers} local Dask worker process{'es' if self.workers != 1 else ''}"

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()

    @property
    def client(self):
        """The ``distributed.Client`` (starting the cluster or connecting on first use);
        None when running in this process."""
        if self.in_process:
            return None
        self.start()
        return self._client

    def start(self):
        """Starts the local cluster, or connects to the scheduler, unless already done."""
        from distributed import Client, LocalCluster
        from distributed.security import Security

        if self.in_process or self._client is not None:
            return
        self._quiet_context = _quiet_dask(self.quiet)
        self._quiet_context.__enter__()
        try:
            if self.scheduler is not None:
                security = Security()  # the user's Dask configuration (distributed.comm.tls.*)
                if self.scheduler.startswith("tls://") and not security.get_connection_args("client").get(
                        "ssl_context"):
                    raise ValueError(f"--scheduler {self.scheduler}: a TLS scheduler needs your client certificate "
                                     "in the Dask configuration (distributed.comm.tls.ca-file, .client.cert, "
                                     ".client.key); none is set")
                if self.scheduler.startswith("tcp://"):
                    self.announce(f"Dask: warning: {self.scheduler} is plain TCP, without authentication: any "
                                  "user who can reach it can run code on its workers")
                try:
                    self._client = Client(self.scheduler, timeout=f"{CONNECT_TIMEOUT_S}s", set_as_default=False,
                                          security=security)
                except (OSError, TimeoutError) as error:
                    raise ValueError(f"--scheduler {self.scheduler}: no Dask scheduler answered within "
                                     f"{CONNECT_TIMEOUT_S:g} s ({type(error).__name__}); start one with "
                                     "`dask scheduler` and give the address it prints") from None
                self._check_remote_workers()
                self.announce(f"Dask: connected to {self.scheduler}, {self._worker_count()} worker(s); "
                              f"dashboard {self._client.dashboard_link}")
            else:
                self.announce(f"Dask: starting a local cluster of {self.workers} worker process(es)…")
                import dask

                # The workers' statistical profiler (the dashboard's Profile page) samples every
                # 10 ms: about 5 % of a link-study solve's time (one worker, trevally N = 5:
                # 15.0 s with it, 14.2 s without). FISHDRAKE_DASK_PROFILE=1 turns it back on.
                profile = os.environ.get("FISHDRAKE_DASK_PROFILE", "") == "1"
                with warnings.catch_warnings(), dask.config.set({"distributed.worker.profile.enabled": profile}):
                    # a busy dashboard port moves elsewhere: the link says where
                    warnings.filterwarnings("ignore", message="Port .* is already in use", category=UserWarning)
                    # TLS, credentials of its own: no other local user's client gets in
                    self._cluster = LocalCluster(n_workers=self.workers, threads_per_worker=1, processes=True,
                                                 host="127.0.0.1", protocol="tls://",
                                                 security=Security.temporary(),
                                                 dashboard_address=self.dashboard_address,
                                                 silence_logs=logging.CRITICAL if self.quiet else logging.WARNING)
                self._client = Client(self._cluster, set_as_default=False)
                self.announce(f"Dask: local cluster of {self.workers} worker process(es); "
                              f"dashboard {self._dashboard_text()}")
        except BaseException:
            self.close()
            raise

    def _dashboard_text(self):
        link = self._client.dashboard_link
        try:
            import bokeh  # noqa: F401  (distributed serves its dashboard only with bokeh)
        except ImportError:
            return f"{link} (served once bokeh ≥ 3.1 is installed: pip install bokeh)"
        return link

    def _worker_count(self):
        return len(self._client.scheduler_info(n_workers=-1).get("workers", {}))

    def _check_remote_workers(self):
        """Every connected worker must have fishdrake installed; a different version is
        only announced."""
        here = installed_version()
        versions = self._client.run(installed_version, on_error="return")
        missing = [worker for worker, v in versions.items() if v is None or isinstance(v, BaseException)]
        if missing:
            raise ValueError(f"--scheduler {self.scheduler}: fishdrake is not installed on worker(s) "
                             f"{', '.join(missing)}; pip install it there (the same version, {here})")
        others = {v for v in versions.values() if v != here}
        if others:
            self.announce(f"Dask: warning: workers run fishdrake {', '.join(sorted(others))}, this is {here}")
        if not versions:
            self.announce(f"Dask: no workers at {self.scheduler} yet; the run waits for `dask worker {self.scheduler}`")
        threaded = [w for w, info in self._client.scheduler_info(n_workers=-1).get("workers", {}).items()
                    if info.get("nthreads", 1) > 1]
        if threaded:
            self.announce(f"Dask: {len(threaded)} worker(s) have several threads but run one fishdrake task at a "
                          "time; start workers with --nthreads 1 --nworkers -1 (one process per core) instead")

    def close(self):
        """Closes the client and the local cluster this executor started (an external scheduler is
        left running)."""
        client, cluster, self._client, self._cluster = self._client, self._cluster, None, None
        try:
            if client is not None:
                client.close()
            if cluster is not None:
                cluster.close()
        finally:
            if self._quiet_context is not None:
                context, self._quiet_context = self._quiet_context, None
                context.__exit__(None, None, None)

    # ------------------------------------------------------------------------- map

    def map(self, function, items, keys=None, *, store=None, extras=None, progress=False, unit="item",
            on_result=None, max_new=None):
        """``function(item)`` for every item, as a list of ``Outcome`` in the items' order.

        ``keys``: a unique string per item (default its index), the resume key in
        ``store`` (a ``ResultStore`` or a path): stored items are not run again, each
        newly finished one is written at once, with ``extras[i]`` (a dict) merged into its
        line. ``progress``: True or a label for a tqdm bar (completed/total, ETA; ``unit``
        names what it counts).
        ``on_result(index, outcome)`` is called here after each item is written; an
        exception from it stops the map (what was written stays). ``max_new``: run at most
        this many missing items (in order), leaving the rest None in the list."""
        items = list(items)
        keys = [str(i) for i in range(len(items))] if keys is None else [str(k) for k in keys]
        if len(keys) != len(items):
            raise ValueError(f"{len(keys)} keys for {len(items)} items")
        if len(set(keys)) != len(keys):
            raise ValueError("the items' keys repeat; give each item a unique key")
        if extras is not None and len(extras) != len(items):
            raise ValueError(f"{len(extras)} extras for {len(items)} items")
        if max_new is not None and (isinstance(max_new, bool) or int(max_new) != max_new or max_new < 0):
            raise ValueError(f"max_new = {max_new!r} must be an integer ≥ 0")
        if store is not None and not isinstance(store, ResultStore):
            store = ResultStore(store)
        finished = store.records()[0] if store is not None else {}
        outcomes = [Outcome(key, finished[key].get("result"), stored=True,
                            run_time_s=finished[key].get("run_time_s", float("nan"))) if key in finished else None
                    for key in keys]
        missing = [i for i, key in enumerate(keys) if key not in finished]
        if max_new is not None:
            missing = missing[: int(max_new)]

        if missing and not self.in_process:
            self.start()  # the cluster starts (and announces its dashboard) before the bar shows
        bar = None
        if progress:
            from tqdm import tqdm

            bar = tqdm(total=len(items), initial=len(items) - sum(o is None for o in outcomes),
                       desc=progress if isinstance(progress, str) else None, unit=unit, file=sys.stderr,
                       dynamic_ncols=True)

        def finish(i, outcome, out):
            if out is not None:
                record = dict(extras[i]) if extras is not None else {}
                record.update(key=outcome.key, result=outcome.result, error=outcome.error or None,
                              run_time_s=outcome.run_time_s)
                if outcome.traceback:
                    record["traceback"] = outcome.traceback
                out.write(record)
            outcomes[i] = outcome
            if bar is not None:
                bar.update(1)
            if on_result is not None:
                on_result(i, outcome)

        try:
            with (store if store is not None else contextlib.nullcontext()) as out:
                if self.in_process:
                    for i in missing:
                        finish(i, _call_here(function, items[i], keys[i]), out)
                elif missing:
                    self._map_on_cluster(function, items, keys, missing, finish, out, bar)
        finally:
            if bar is not None:
                bar.close()
        return outcomes

    def _map_on_cluster(self, function, items, keys, missing, finish, out, bar):
        from distributed import as_completed

        client = self.client
        inner = getattr(function, "func", function)  # a functools.partial names its function
        name = getattr(inner, "__name__", "item").strip("<>_") or "item"
        token = uuid.uuid4().hex[:8]  # two runs on one scheduler never share a task key
        futures = {}
        for i in missing:
            future = client.submit(_run_alone, function, items[i], key=f"fishdrake-{name}-{token}-{i}", retries=0,
                                   pure=False)
            futures[future] = i
        completed = as_completed(list(futures), loop=client.loop)
        watch = _WorkerWatch(self, bar)
        try:
            while futures:
                done = completed.next_batch(block=False)
                if not done:
                    watch.check()
                    time.sleep(_POLL_S)
                    continue
                for future in done:
                    i = futures.pop(future)
                    try:
                        value, seconds = future.result()
                        outcome = Outcome(keys[i], value, run_time_s=seconds)
                    except Exception as error:  # the item's own exception, or KilledWorker / cancellation
                        outcome = _failed(keys[i], error)
                    future.release()
                    finish(i, outcome, out)
                watch.check()
        except BaseException:
            if futures:
                client.cancel(list(futures))
            raise


_POLL_S = 0.2  # how often a map on a cluster looks for finished items while none is ready
WORKER_CHECK_S = 2.0  # how often it counts the cluster's workers


class _WorkerWatch:
    """Counts a cluster's workers every ``WORKER_CHECK_S`` while a map waits: the bar shows
    the count, and a cluster that has lost every worker says so once (and again when
    workers are back), so a sweep never waits silently on nobody."""

    def __init__(self, executor, bar):
        self.executor, self.bar = executor, bar
        self.checked = -float("inf")
        self.lost = False

    def check(self):
        if time.monotonic() - self.checked < WORKER_CHECK_S:
            return
        self.checked = time.monotonic()
        count = self.executor._worker_count()
        if self.bar is not None:
            self.bar.set_postfix_str(f"{count} workers" if count else "no workers: waiting", refresh=True)
        if count == 0 and not self.lost:
            self.lost = True
            where = (f"start `dask worker {self.executor.scheduler}`" if self.executor.scheduler is not None
                     else "the local cluster has none left")
            self.executor.announce(f"Dask: every worker is gone; the unfinished items wait for a worker ({where}). "
                                   "What finished is kept; Ctrl-C stops")
        elif count and self.lost:
            self.lost = False
            self.executor.announce(f"Dask: {count} worker(s) back; the items go on")


def _call_here(function, item, key):
    try:
        value, seconds = _run_alone(function, item)
        return Outcome(key, value, run_time_s=seconds)
    except Exception as error:
        return _failed(key, error)


def map_items(function, items, keys=None, *, workers=None, scheduler=None, **options):
    """``Executor(workers, scheduler).map(function, items, keys, **options)`` in one call,
    closing the cluster afterwards."""
    with Executor(workers, scheduler) as executor:
        return executor.map(function, items, keys, **options)

