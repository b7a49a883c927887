"""The study over species and N: each (species, N) solve one task on the executor (a local
Dask cluster or a scheduler, resumable through its store), the tasks' progress in solves
(``solve_count``), each N seeded from the N − 1 optimum with an idle joint
(``reseed_design``), and the keys the stores file a solve under (``solve_settings``,
``solve_key``). One design's solves are ``solve.optimize_design``."""

from fishdrake.study.records import digest, plain, solve_constants
from fishdrake.study.solve import (DEFAULT_BUDGET_RANDOM_STARTS, DEFAULT_PARETO_FRACTIONS, DEFAULT_RANDOM_STARTS,
                                   DEFAULT_S_SUM_BUDGET_FACTOR, DESIGN_SIGNATURE, STUDY_LINK_COUNTS, optimize_design,
                                   polishes, reseed_design, solve_count)

def _reseed_task(task):
    """One design seeded from its N − 1 optimum, as an executor task: (species, N, options,
    the N-link record, the (N − 1)-link record)."""
    from fishdrake.study.records import from_record, to_record

    name, n, options, record, previous = task
    result = reseed_design(name, n, from_record(record), from_record(previous), **options)
    return to_record(result)


SOLVE_TOPIC = "fishdrake-study-solve"


def _tick_solve():
    """One solve finished: on a Dask worker an event on SOLVE_TOPIC for the client's bar."""
    from distributed import get_worker

    get_worker().log_event(SOLVE_TOPIC, 1)


def _design_task(task):
    """One design of the link study, as an executor task: (species, N, options, as_record)."""
    from fishdrake.study.records import to_record

    name, n, options, as_record = task
    result = optimize_design(name, n, **options)
    return to_record(result) if as_record else result


def link_study(species_names=None, link_counts=STUDY_LINK_COUNTS, progress=None, executor=None, store=None,
               solve_progress=None, seed_from_fewer=True, **options):
    """``optimize_design`` for every species and N, in that order; ``progress`` (a tqdm
    bar) is updated once per design, ``solve_progress`` once per solve (total:
    ``solve_count`` per design). ``executor`` (a ``fishdrake.executor.Executor``) runs the
    designs, e.g. on Dask worker processes; default: one after the other in this process.
    ``store`` (a path or ``ResultStore``): every finished design is written there at once,
    and designs it already holds (same species, N and everything they are solved with,
    ``solve_settings``: the options with their defaults filled in and resolved, the
    solve's constants) are read back, not solved again. A design that raises stops the study with a RuntimeError naming it.
    ``seed_from_fewer``: then each N whose N − 1 was solved is seeded from it (``reseed_design``,
    a second round on the executor, stored under ``seeded_key``)."""
    from fishdrake.executor import Executor, ResultStore
    from fishdrake.species import SPECIES_NAMES
    from fishdrake.study.records import from_record

    names = SPECIES_NAMES if species_names is None else tuple(species_names)
    executor = Executor(workers=0) if executor is None else executor
    client = None if executor.in_process or solve_progress is None else executor.client
    task_options = dict(options)
    if solve_progress is not None:
        task_options["on_solve"] = (lambda: solve_progress.update(1)) if client is None else _tick_solve
    # The most links first: the longest solves start first, so the workers finish together.
    tasks = sorted([(name, n, task_options, store is not None) for name in names for n in link_counts],
                   key=lambda task: -task[1])
    keys = [solve_key(name, n, options) for name, n, _, _ in tasks]  # what each is solved with
    per_design = solve_count(options.get("pareto_fractions", DEFAULT_PARETO_FRACTIONS),
                             options.get("speed_design", True), options.get("optimize_drive", True),
                             polishes(options), options.get("s_sum_budget_factor", DEFAULT_S_SUM_BUDGET_FACTOR)
                             is not None, options.get("random_starts_per_point", DEFAULT_RANDOM_STARTS),
                             options.get("budget_random_starts", DEFAULT_BUDGET_RANDOM_STARTS))
    if store is not None and solve_progress is not None:  # designs solved before (a resumed study)
        stored = ResultStore(store).records()[0] if not isinstance(store, ResultStore) else store.records()[0]
        solve_progress.update(per_design * sum(key in stored for key in keys))

    def on_result(i, outcome):
        if progress is not None:
            progress.update(1)
        result = outcome.result
        fits = result.get("infeasible_reason") == "" if isinstance(result, dict) else getattr(result, "fits", False)
        if solve_progress is not None and not (outcome.ok and fits):  # it made no solves (or failed mid-way)
            solve_progress.update(per_design)

    if client is not None:
        client.subscribe_topic(SOLVE_TOPIC, lambda event: solve_progress.update(1))
    try:
        outcomes = executor.map(_design_task, tasks, keys, store=store, on_result=on_result)
    finally:
        if client is not None:
            client.unsubscribe_topic(SOLVE_TOPIC)
    for (name, n, _, _), outcome in zip(tasks, outcomes):
        if not outcome.ok:
            raise RuntimeError(f"link study: {name}, N = {n} failed: {outcome.error}")
    found = {(name, n): from_record(o.result) if store is not None else o.result
             for (name, n, _, _), o in zip(tasks, outcomes)}
    if seed_from_fewer:
        found.update(_seed_from_fewer(found, names, options, executor, store))
    return [found[name, n] for name in names for n in link_counts]  # species by species, N ascending


def seeded_key(key):
    """The store key of a design seeded from its N − 1 optimum (``reseed_design``)."""
    return key + ":seeded"


def _seed_from_fewer(found, names, options, executor, store):
    """Every (species, N) whose N − 1 is in ``found`` seeded from it (``reseed_design``), on
    the executor, stored under ``seeded_key``. Returns {(species, N): result}."""
    from fishdrake.study.records import from_record, to_record

    pairs = [(name, n) for (name, n) in found if (name, n - 1) in found and found[name, n].fits
             and found[name, n - 1].fits and found[name, n].front]
    if not pairs:
        return {}
    plain = {k: v for k, v in options.items() if k != "on_solve"}
    tasks = [(name, n, plain, to_record(found[name, n]), to_record(found[name, n - 1])) for name, n in pairs]
    keys = [seeded_key(solve_key(name, n, plain)) for name, n in pairs]
    outcomes = executor.map(_reseed_task, tasks, keys, store=store)
    for (name, n), outcome in zip(pairs, outcomes):
        if not outcome.ok:
            raise RuntimeError(f"link study: seeding {name}, N = {n} from N = {n - 1} failed: {outcome.error}")
    return {pair: from_record(o.result) for pair, o in zip(pairs, outcomes)}


def solve_settings(species_name, num_links, options):
    """Everything ``optimize_design(species_name, num_links, **options)`` solves with, as
    reprs: every keyword argument with its default filled in, the defaults it resolves
    (the water model, the species' virtual mass and frequency, the servo gains), the
    built tail's design, the solve modules' constants and the package version. A stored
    design is reused only when all of these are the same. Raises TypeError for an option
    ``optimize_design`` does not take."""
    from fishdrake.executor import installed_version
    from fishdrake.scenario import HydroConfig
    from fishdrake.species import get_species
    from fishdrake.study.models import study_virtual_mass
    from fishdrake.study.servo_model import default_gains
    from fishdrake.tail_model import TailDesign

    given = {k: v for k, v in options.items() if k != "on_solve"}
    bound = DESIGN_SIGNATURE.bind(species_name, num_links, **given)
    bound.apply_defaults()
    settings = {k: v for k, v in bound.arguments.items() if k not in ("species", "num_links", "on_solve")}
    settings["hydro"] = HydroConfig() if settings["hydro"] is None else settings["hydro"]
    settings["virtual_mass_kg_m"] = study_virtual_mass(species_name, settings["virtual_mass_kg_m"], settings["hydro"])
    if settings["frequency_hz"] is None:
        settings["frequency_hz"] = get_species(species_name).wave.frequency_hz
    if settings["gains"] is None and settings["servo_loop"]:
        settings["gains"] = default_gains(num_links)
    settings = {k: repr(plain(v)) for k, v in settings.items()}
    settings.update(solve_constants(), tail=repr(TailDesign()), version=repr(installed_version()))
    return settings


def solve_key(species_name, num_links, options):
    """The store key of one design: "species:N:" and a hash of ``solve_settings``."""
    return f"{species_name}:{int(num_links)}:{digest(solve_settings(species_name, num_links, options))[:16]}"
