"""Once the load cell has spoken protocol 2, an old-format line is never a reading (issue 29):
a joined pair of protocol-2 lines that happens to look like ``HX711,<digits>`` is a bad
line, and a stream that falls back to the old format is a fault."""

import random

import pytest

from fishdrake.hardware import loadcell as lc


def _reader():
    return lc.LoadCellReader("/dev/null-not-opened", warn=None)


def _feed(reader, lines, t0=0.0):
    for k, line in enumerate(lines):
        reader._take(line.encode(), t0 + 0.1 * k)


def _good(seqs, raw=1000):
    return [lc.format_line(s, raw) for s in seqs]


def test_old_shaped_line_after_protocol_2_is_a_bad_line_not_a_reading():
    reader = _reader()
    monitor = lc.LoadCellMonitor(reader, stall_s=None, stall_action="stop")
    _feed(reader, _good(range(3)))
    assert monitor.sample(0.3)[2] == []
    _feed(reader, ["HX711,1000010"])  # HX711,1000 + 010: lost bytes between two lines
    thrust_raws = [raw for _, raw in reader.samples]
    assert thrust_raws == [1000, 1000, 1000] and reader.total == 3
    assert reader.counts["old_after_protocol_2"] == 1 and reader.counts["old_format"] == 0
    assert reader.protocol == 2 and not reader.downgraded
    _, _, flags = monitor.sample(0.4)
    assert flags == ["cell_bad_line"] and monitor.pending_fault is None  # one line: flagged, not a fault
    _feed(reader, _good(range(3, 5)))
    assert monitor.sample(0.6)[2] == []
    assert monitor.report()["lines"]["old_format_after_protocol_2"] == 1


def test_protocol_2_banner_alone_makes_old_lines_bad():
    reader = _reader()
    _feed(reader, [lc.BANNER, "HX711,1234"])
    assert reader.total == 0 and reader.counts["old_after_protocol_2"] == 1


def test_old_stream_from_the_start_is_still_read_with_one_warning():
    warnings = []
    reader = lc.LoadCellReader("/dev/null-not-opened", warn=warnings.append)
    _feed(reader, ["fishdrake-hx711 ready gain=128", "HX711,1200", "HX711,1201"])
    assert [raw for _, raw in reader.samples] == [1200, 1201] and reader.protocol == 1 and len(warnings) == 1


@pytest.mark.parametrize("action, fault", [("stop", True), ("flag", False)])
def test_downgrade_is_a_fault_under_stop_and_flagged_under_flag(action, fault):
    warnings = []
    reader = lc.LoadCellReader("/dev/null-not-opened", warn=warnings.append)
    monitor = lc.LoadCellMonitor(reader, stall_s=None, stall_action=action)
    _feed(reader, _good(range(5)))
    monitor.sample(0.5)
    _feed(reader, ["HX711,1500", "HX711,1501"])  # two in a row: bad lines, not yet a downgrade
    assert monitor.sample(0.6)[2] == ["cell_bad_line"] and monitor.pending_fault is None
    _feed(reader, ["HX711,1502"])
    assert reader.downgraded and reader.downgrades == 1 and len(warnings) == 1
    assert reader.total == 5  # none of the old lines became a reading
    _, _, flags = monitor.sample(0.7)
    assert set(flags) == {"cell_bad_line", "cell_downgrade"}
    if fault:
        assert isinstance(monitor.pending_fault, lc.LoadCellFault)
        assert monitor.pending_fault.kind == "cell_downgrade"
        assert "fell back to the old line format" in str(monitor.pending_fault)
    else:
        assert monitor.pending_fault is None
    _feed(reader, ["HX711,1503"])
    assert "cell_downgrade" in monitor.sample(0.8)[2] and monitor.pending_fault is None  # one fault per downgrade
    assert monitor.report()["downgrades"] == 1


def test_a_good_line_between_old_lines_resets_the_count():
    reader = _reader()
    _feed(reader, _good(range(2)) + ["HX711,1", "HX711,2"] + _good([2]) + ["HX711,3", "HX711,4"])
    assert not reader.downgraded and reader.counts["old_after_protocol_2"] == 4 and reader.total == 3


def test_downgrade_lines_is_checked():
    with pytest.raises(ValueError, match=r"downgrade_lines 0: allowed a whole number ≥ 1"):
        lc.LoadCellReader("/dev/null-not-opened", downgrade_lines=0)


def test_random_joins_of_protocol_2_lines_never_become_readings():
    """The issue's measurement: two protocol-2 lines joined at random cut points. Before,
    1.25 % of them parsed as an old-format reading; now none is a reading (each is a
    bad line: checksum, garbled or old-format-after-protocol-2)."""
    rng = random.Random(29)
    reader = _reader()
    _feed(reader, _good(range(2)))
    joins = 0
    old_shaped = 0
    for _ in range(20000):
        a = lc.format_line(rng.randrange(65536), rng.randrange(-50000, 200000))
        b = lc.format_line(rng.randrange(65536), rng.randrange(-50000, 200000))
        line = a[:rng.randrange(1, len(a))] + b[rng.randrange(1, len(b)):]
        kind, _, _ = lc.parse_sample(line)
        if kind == "ok":
            continue  # the CRC check's own 1-in-256 chance: not this concern
        joins += 1
        old_shaped += kind == "old"
        before = reader.total
        reader._take(line.encode(), 1.0)
        reader._take(lc.format_line(0, 1000).encode(), 1.0)  # a good line follows each join
        assert reader.total == before + 1  # only the good line was read
    assert old_shaped > 50  # the joins do include old-shaped lines (≈1 %), and none was read
    assert reader.counts["old_after_protocol_2"] == old_shaped and not reader.downgraded


def test_emulated_stream_downgrade_mid_run(tmp_path, monkeypatch):
    monkeypatch.setenv("FISHDRAKE_LOCK_DIR", str(tmp_path / "locks"))
    with lc.LoadCellEmulator(rate_hz=50, offset_counts=1000.0, noise_counts=0.0) as emu:
        with lc.LoadCellReader(emu.device_path) as reader:
            monitor = lc.LoadCellMonitor(reader, stall_s=None, stall_action="stop")
            reader.wait_for_samples(5)
            emu.downgrade()
            import time
            deadline = time.monotonic() + 60
            while not reader.downgraded and time.monotonic() < deadline:
                time.sleep(0.02)
            total = reader.total
            _, _, flags = monitor.sample(time.monotonic())
            assert reader.downgraded and "cell_downgrade" in flags
            assert monitor.pending_fault.kind == "cell_downgrade"
            time.sleep(0.2)
            assert reader.total == total  # the old-format stream gives no readings


def test_dry_run_with_a_downgraded_stream_ends_as_a_load_cell_fault(tmp_path, monkeypatch):
    """Before: one warning, 0 rows flagged, the run "completed". Now: the rows from the
    downgrade on are flagged and the run ends as a cell_downgrade fault, torque off."""
    import csv
    import importlib.util
    import json
    import pathlib

    from fishdrake.hardware.rig import save_rig
    from hw_support import make_rig, run_into

    repo = pathlib.Path(__file__).resolve().parents[1]
    spec = importlib.util.spec_from_file_location("run_tail", repo / "hw" / "run_tail.py")
    run_tail = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(run_tail)
    rig = make_rig("/dev/null-not-used", control_period_s=0.01)
    save_rig(rig, tmp_path / "rig.yaml")
    monkeypatch.setenv("FISHDRAKE_LOCK_DIR", str(tmp_path / "locks"))
    code, folders = run_into(run_tail, tmp_path, tmp_path / "rig.yaml", "--dry-run", "--duration", "6",
                             "--inject", "celldowngrade@1.0")
    summary = json.loads((folders[0] / "summary.json").read_text())
    with open(folders[0] / "samples.csv", newline="") as f:
        rows = list(csv.DictReader(f))
    assert code == 3 and summary["status"] == "fault"
    assert summary["faults"]["ended_by"]["kind"] == "cell_downgrade"
    assert "cell_downgrade" in rows[-1]["flags"] and float(rows[-1]["t_s"]) < 5.0
    assert summary["load_cell"]["downgrades"] == 1
    assert summary["load_cell"]["lines"]["old_format_after_protocol_2"] >= lc.DOWNGRADE_LINES
    assert summary["torque_off"]["all_acknowledged"]
