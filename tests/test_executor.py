"""The executor's contract, in this process: results in the items' order, resume keyed by
id, failures recorded and retried, the store's line discipline. (Dask clusters:
test_sweep_distributed.py.)"""

import json
import math

import pytest

from fishdrake.executor import Executor, ResultStore, default_workers, parse_scheduler_address


def square(x):
    if x == 3:
        raise ValueError("three is not allowed\nsecond line")
    return x * x


class Calls:
    def __init__(self, function):
        self.function, self.items = function, []

    def __call__(self, item):
        self.items.append(item)
        return self.function(item)


def test_map_keeps_the_order_and_records_a_raising_item():
    outcomes = Executor(workers=0).map(square, [1, 2, 3, 4])
    assert [o.result for o in outcomes] == [1, 4, None, 16]
    assert [o.ok for o in outcomes] == [True, True, False, True]
    assert outcomes[2].error == "ValueError: three is not allowed"
    assert "square" in outcomes[2].traceback
    assert all(o.run_time_s >= 0 for o in outcomes if o.ok) and math.isnan(outcomes[2].run_time_s)


def test_resume_by_key_runs_only_the_missing_and_the_failed(tmp_path):
    path = tmp_path / "items.jsonl"
    keys = ["a", "b", "c", "d"]
    first = Calls(square)
    part = Executor(workers=0).map(first, [1, 2, 3, 4], keys, store=path, max_new=3,
                                   extras=[{"x": x} for x in (1, 2, 3, 4)])
    assert first.items == [1, 2, 3] and part[3] is None
    lines = [json.loads(line) for line in path.read_text().splitlines()]
    assert [(r["key"], r["x"], r["result"], r["error"]) for r in lines] == [
        ("a", 1, 1, None), ("b", 2, 4, None), ("c", 3, None, "ValueError: three is not allowed")]

    second = Calls(lambda x: -1 if x == 3 else square(x))  # "c" now succeeds
    full = Executor(workers=0).map(second, [1, 2, 3, 4], keys, store=path)
    assert second.items == [3, 4]
    assert [(o.result, o.stored) for o in full] == [(1, True), (4, True), (-1, False), (16, False)]
    finished, failed = ResultStore(path).records()
    assert set(finished) == set(keys) and failed == {}

    third = Calls(square)
    assert [o.result for o in Executor(workers=0).map(third, [1, 2, 3, 4], keys, store=path)] == [1, 4, -1, 16]
    assert third.items == []


def test_store_ignores_a_cut_line_and_starts_the_next_on_a_fresh_line(tmp_path):
    path = tmp_path / "items.jsonl"
    path.write_text('{"key": "a", "result": 1, "error": null}\n{"key": "b", "res')
    with ResultStore(path) as store:
        store.write({"key": "c", "result": 3, "error": None})
    finished, _ = ResultStore(path).records()
    assert {k: r["result"] for k, r in finished.items()} == {"a": 1, "c": 3}


def test_an_exception_from_the_callback_stops_the_map_and_keeps_what_was_written(tmp_path):
    path = tmp_path / "items.jsonl"

    def stop(index, outcome):
        if index == 1:
            raise KeyboardInterrupt  # Ctrl-C right after the second item was written

    with pytest.raises(KeyboardInterrupt):
        Executor(workers=0).map(square, [1, 2, 4], ["a", "b", "c"], store=path, on_result=stop)
    assert set(ResultStore(path).records()[0]) == {"a", "b"}


def test_arguments_are_checked():
    assert default_workers() >= 1
    assert Executor().workers == default_workers()
    with pytest.raises(ValueError, match="workers = -2 must be an integer ≥ 0"):
        Executor(workers=-2)
    with pytest.raises(ValueError, match="workers = 1.5"):
        Executor(workers=1.5)
    with pytest.raises(ValueError, match="not both"):
        Executor(workers=2, scheduler="127.0.0.1:8786")
    with pytest.raises(ValueError, match="--scheduler 'tcp://:8786' is not a Dask scheduler address"):
        Executor(scheduler="tcp://:8786")
    assert parse_scheduler_address(" tcp://10.0.0.5:8786 ", allow_plain_tcp=True) == "tcp://10.0.0.5:8786"
    assert parse_scheduler_address("[::1]:8786") == "tcp://[::1]:8786"
    with pytest.raises(ValueError, match="keys repeat"):
        Executor(workers=0).map(square, [1, 2], ["a", "a"])
    with pytest.raises(ValueError, match="max_new = -1"):
        Executor(workers=0).map(square, [1], max_new=-1)
