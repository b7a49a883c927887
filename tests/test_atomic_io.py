"""Whole-file stores: old file or new file after a kill or an error, never an empty one."""

import json
import os
import random
import signal
import stat
import subprocess
import sys
import textwrap
import time

import pytest

from fishdrake.atomic_io import open_atomic, write_json_atomic, write_text_atomic


def test_write_text_and_json_round_trip(tmp_path):
    path = tmp_path / "a.txt"
    write_text_atomic(path, "héllo\n")
    assert path.read_text(encoding="utf-8") == "héllo\n"
    write_json_atomic(tmp_path / "b.json", {"x": 1.5, "y": [1, 2]}, indent=2, sort_keys=True)
    assert json.loads((tmp_path / "b.json").read_text()) == {"x": 1.5, "y": [1, 2]}
    assert (tmp_path / "b.json").read_text().endswith("}\n")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a.txt", "b.json"]  # no temporary left


def test_unencodable_object_leaves_old_file(tmp_path):
    path = tmp_path / "s.json"
    write_json_atomic(path, {"old": True})
    with pytest.raises(TypeError):
        write_json_atomic(path, {"new": object()})
    assert json.loads(path.read_text()) == {"old": True}
    assert [p.name for p in tmp_path.iterdir()] == ["s.json"]


def test_error_inside_block_leaves_old_file(tmp_path):
    path = tmp_path / "t.csv"
    write_text_atomic(path, "a,b\n1,2\n")
    with pytest.raises(RuntimeError):
        with open_atomic(path) as f:
            f.write("a,b\n")
            raise RuntimeError("fault half-way")
    assert path.read_text() == "a,b\n1,2\n"
    assert [p.name for p in tmp_path.iterdir()] == ["t.csv"]


def test_mode_kept_and_symlink_not_followed(tmp_path):
    path = tmp_path / "kept.json"
    path.write_text("{}")
    os.chmod(path, 0o600)
    write_json_atomic(path, [1])
    assert stat.S_IMODE(os.stat(path).st_mode) == 0o600
    victim = tmp_path / "victim.txt"
    victim.write_text("precious")
    link = tmp_path / "link.json"
    link.symlink_to(victim)
    write_json_atomic(link, [2])
    assert victim.read_text() == "precious"  # the link was replaced, not written through
    assert not link.is_symlink() and json.loads(link.read_text()) == [2]


def test_new_file_mode_follows_umask(tmp_path):
    old = os.umask(0o027)
    try:
        write_text_atomic(tmp_path / "u.txt", "x")
    finally:
        os.umask(old)
    assert stat.S_IMODE(os.stat(tmp_path / "u.txt").st_mode) == 0o640


def test_rejects_bytes():
    with pytest.raises(TypeError, match="must be str, not bytes"):
        write_text_atomic("/nonexistent/x", b"x")


_WRITER = textwrap.dedent("""
    import pathlib, sys
    from fishdrake.hardware.run_log import _write_summary
    folder = pathlib.Path(sys.argv[1])
    big = ["x" * 200] * 20000  # ~4 MB of JSON: each write takes a while
    print("ready", flush=True)
    n = 0
    while True:
        _write_summary({"n": n, "status": "completed", "pad": big[: 1000 + (n % 2) * 19000]}, folder, "stamp")
        n += 1
""")


def test_summary_survives_repeated_sigkill(tmp_path):
    """run_tail's summary writer killed (SIGKILL) at random instants while it rewrites
    summary.json, 25 times: each time the file is absent or whole, valid JSON."""
    rng = random.Random(29)
    seen = 0
    for trial in range(25):
        folder = tmp_path / f"run{trial % 5}"
        folder.mkdir(exist_ok=True)
        child = subprocess.Popen([sys.executable, "-c", _WRITER, str(folder)], stdout=subprocess.PIPE,
                                 stderr=subprocess.PIPE, text=True)
        try:
            assert child.stdout.readline().strip() == "ready", child.stderr.read()
            time.sleep(rng.uniform(0.0, 0.3))
        finally:
            child.send_signal(signal.SIGKILL)
            child.wait(timeout=30)
        summary = folder / "summary.json"
        if summary.exists():
            record = json.loads(summary.read_text())  # raises on an empty or cut file
            assert record["status"] == "completed" and isinstance(record["n"], int)
            seen += 1
    assert seen > 0  # the kills did land after whole writes, so the files were read


def test_atomic_path_keeps_suffix_and_replaces_only_on_success(tmp_path):
    from fishdrake.atomic_io import atomic_path

    path = tmp_path / "table.parquet"
    path.write_bytes(b"old")
    with pytest.raises(ValueError):
        with atomic_path(path) as temporary:
            assert temporary.endswith(".parquet") and os.path.dirname(temporary) == str(tmp_path)
            with open(temporary, "wb") as f:
                f.write(b"half")
            raise ValueError("writer failed")
    assert path.read_bytes() == b"old" and [p.name for p in tmp_path.iterdir()] == ["table.parquet"]
    with atomic_path(path) as temporary:
        with open(temporary, "wb") as f:
            f.write(b"new")
    assert path.read_bytes() == b"new" and [p.name for p in tmp_path.iterdir()] == ["table.parquet"]
