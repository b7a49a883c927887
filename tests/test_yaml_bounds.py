"""YAML inputs bounded in size, nesting and expanded values, each refused in one line
before it is parsed (issue 29, item 7)."""

import time

import pytest

from fishdrake.schema_check import MAX_YAML_BYTES, MAX_YAML_DEPTH, MAX_YAML_NODES, check_yaml_bounds


def _nested(depth):
    return "species: " + "[" * depth + "]" * depth + "\n"


def _alias_bomb(levels):
    """Each level a list of ten aliases of the one before: 10**(levels + 1) values expanded."""
    text = "a0: &a0 [x, x, x, x, x, x, x, x, x, x]\n"
    for k in range(1, levels + 1):
        text += f"a{k}: &a{k} [" + ", ".join([f"*a{k - 1}"] * 10) + "]\n"
    return text


def test_bounds_are_far_above_the_shipped_files():
    from fishdrake.scenarios import default_path
    text = open(default_path()).read()
    check_yaml_bounds(text, "species.yaml")
    assert len(text.encode()) * 100 < MAX_YAML_BYTES
    check_yaml_bounds(_nested(MAX_YAML_DEPTH - 1), "x")  # at the bound: accepted


@pytest.mark.parametrize("text, message", [
    (_nested(100_000), rf"x: nested more than {MAX_YAML_DEPTH} levels deep \(line 1\); allowed: at most "
                       rf"{MAX_YAML_DEPTH} levels"),
    (_nested(MAX_YAML_DEPTH + 1), "nested more than"),
    ("k: [" + "1, " * MAX_YAML_NODES + "1]", rf"more than {MAX_YAML_NODES} values"),
    (_alias_bomb(8), rf"more than {MAX_YAML_NODES} values \(aliases expanded\)"),
    ("k: " + "x" * (MAX_YAML_BYTES + 1), rf"x: {MAX_YAML_BYTES + 4} bytes is too large for a YAML input; "
                                         rf"allowed: at most {MAX_YAML_BYTES} bytes"),
    ("k: " + "é" * (MAX_YAML_BYTES // 2), "bytes is too large"),  # counted in UTF-8 bytes, not characters
])
def test_refused_in_one_line(text, message):
    with pytest.raises(ValueError, match=message) as caught:
        check_yaml_bounds(text, "x")
    assert "\n" not in str(caught.value)


def test_a_small_alias_use_is_fine():
    check_yaml_bounds(_alias_bomb(2), "x")  # 1,000 values expanded


def _write(path, text):
    path.write_text(text)
    return path


def test_scenario_files_are_refused_before_parsing(tmp_path):
    from fishdrake.scenario import load_scenario

    deep = _write(tmp_path / "deep.yaml", _nested(100_000))
    with pytest.raises(ValueError, match=rf"deep.yaml: nested more than {MAX_YAML_DEPTH} levels"):
        load_scenario(deep)
    bomb = _write(tmp_path / "bomb.yaml", _alias_bomb(8))
    with pytest.raises(ValueError, match="aliases expanded"):
        load_scenario(bomb)
    with pytest.raises(ValueError, match="the overrides: nested more than"):
        load_scenario(scenario_name="trevally", scenario_text=_nested(1000))
    big = tmp_path / "big.yaml"
    with open(big, "w") as f:  # 100 MB: before, still parsing after 120 s at 456 MB
        f.write("species: trevally\nnotes:\n")
        f.truncate(100_000_000)
    start = time.process_time()
    with pytest.raises(ValueError, match=r"big.yaml: 100000000 bytes is too large for a YAML input"):
        load_scenario(big)
    assert time.process_time() - start < 1.0  # refused from its size alone (CPU time, not a wall-clock race)


def test_rig_files_are_refused_before_parsing(tmp_path):
    from fishdrake.hardware.rig import load_rig

    with pytest.raises(ValueError, match=r"rig config .*deep.yaml: nested more than"):
        load_rig(_write(tmp_path / "deep.yaml", "port: " + "[" * 100_000 + "]" * 100_000))
    with pytest.raises(ValueError, match=r"rig config \(text\): more than .* values \(aliases expanded\)"):
        load_rig(data=_alias_bomb(8))
    big = tmp_path / "big.yaml"
    with open(big, "w") as f:
        f.truncate(MAX_YAML_BYTES + 1)
    with pytest.raises(ValueError, match=rf"rig config .*big.yaml: {MAX_YAML_BYTES + 1} bytes is too large"):
        load_rig(big)


def test_sweep_values_are_bounded():
    from fishdrake.sweep import parse_parameter

    with pytest.raises(ValueError, match="nested more than"):
        parse_parameter("frequency_hz=" + "[" * 50_000 + "]" * 50_000)
