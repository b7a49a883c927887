"""The rig file: one list of bad inputs, each refused before anything opens with one
message that names the file, the key, the bad value and what is allowed, through
``load_rig`` and through hw/run_tail.py (exit 2, no run folder, no byte on the bus)."""

import importlib.util
import pathlib
import re

import pytest

from fishdrake.hardware.rig import load_rig, save_rig

from hw_support import ServoBusEmulator, make_rig

REPO = pathlib.Path(__file__).resolve().parents[1]
spec = importlib.util.spec_from_file_location("run_tail", REPO / "hw" / "run_tail.py")
run_tail = importlib.util.module_from_spec(spec)
spec.loader.exec_module(run_tail)

GOOD = """\
port: {port}
baud: 1000000
control_period_s: 0.01
error_budget_s: 0.15
max_retries: 2
health_check_every: 2
joints:
  - {{name: joint1, id: 1, lower_limit_rad: -1.0472, upper_limit_rad: 1.0472, p_gain: 800, i_gain: 0, d_gain: 0}}
  - {{name: joint2, id: 2, lower_limit_rad: -1.0472, upper_limit_rad: 1.0472, p_gain: 800, i_gain: 0, d_gain: 0}}
  - {{name: joint3, id: 3, lower_limit_rad: -1.0472, upper_limit_rad: 1.0472, p_gain: 3000, i_gain: 0, d_gain: 250}}
load_cell: {{port: ""}}
"""

JOINT3 = "  - {name: joint3, id: 3, lower_limit_rad: -1.0472, upper_limit_rad: 1.0472, p_gain: 3000, i_gain: 0, d_gain: 250}"


def _replace(old, new):
    def edit(text):
        assert old in text, old
        return text.replace(old, new)
    return edit


def _drop_line(prefix):
    return lambda text: "\n".join(line for line in text.splitlines() if not line.startswith(prefix)) + "\n"


# (case, edit of the good text, pattern the message must match after "rig config <file>: ")
BAD_TEXT = [
    ("nan error budget", _replace("error_budget_s: 0.15", "error_budget_s: .nan"),
     r"error_budget_s = nan s is not allowed; allowed: a finite number in \[0, 10\] s"),
    ("inf error budget", _replace("error_budget_s: 0.15", "error_budget_s: .inf"),
     r"error_budget_s = inf s is not allowed; allowed: a finite number in \[0, 10\] s"),
    ("health check never", _replace("health_check_every: 2", "health_check_every: 0"),
     r"health_check_every = 0 is out of range; allowed: 1–1000"),
    ("retries unbounded", _replace("max_retries: 2", "max_retries: 1000000"),
     r"max_retries = 1000000 is out of range; allowed: 0–10"),
    ("retries negative", _replace("max_retries: 2", "max_retries: -1"), r"max_retries = -1 is out of range"),
    ("missing port", _drop_line("port:"), r"port: is required \(never defaulted"),
    ("missing baud", _drop_line("baud:"), r"baud: is required"),
    ("missing joints", lambda t: t.split("joints:")[0] + "load_cell: {port: \"\"}\n", r"joints: is required"),
    ("missing joint id", _replace(JOINT3, JOINT3.replace("id: 3, ", "")), r"joints\[2\]\.id: is required"),
    ("missing joint limit", _replace(JOINT3, JOINT3.replace("upper_limit_rad: 1.0472, ", "")),
     r"joints\[2\]\.upper_limit_rad: is required"),
    ("missing joint gain", _replace(JOINT3, JOINT3.replace(", d_gain: 250", "")), r"joints\[2\]\.d_gain: is required"),
    ("duplicate key", _replace("max_retries: 2", "max_retries: 2\nmax_retries: 3"),
     r"not valid YAML at line \d+, column \d+: duplicate key 'max_retries'"),
    ("duplicate joint key", _replace(JOINT3, JOINT3.replace("id: 3", "id: 3, id: 4")), r"duplicate key 'id'"),
    ("not yaml", lambda t: "port: [unclosed\n", r"not valid YAML at line"),
    ("joints as a map", lambda t: t.split("joints:")[0] + "joints: {joint1: {id: 1}}\n",
     r"joints = \{'joint1': \{'id': 1\}\} is not allowed; allowed: a list of joint mappings"),
    ("top level a list", lambda t: "- 1\n- 2\n", r"top level = \[1, 2\] is not allowed; allowed: a mapping"),
    ("empty file", lambda t: "", r"is empty"),
    ("word for an int", _replace("baud: 1000000", "baud: fast"), r"baud = 'fast' is not allowed; allowed: an integer"),
    ("word for a gain", _replace("p_gain: 3000", "p_gain: high"), r"joints\[2\]\.p_gain = 'high' is not allowed; allowed: an integer"),
    ("bool for an int", _replace("max_retries: 2", "max_retries: true"), r"max_retries = True is not allowed; allowed: an integer"),
    ("unknown key", _replace("max_retries: 2", "max_retry: 2"), r"max_retry: unknown key; allowed keys: port, baud"),
    ("unknown joint key", _replace("d_gain: 250", "d_gain: 250, pgain: 3"), r"joints\[2\]\.pgain: unknown key"),
    ("load cell on the servo port", _replace('load_cell: {port: ""}', "load_cell: {port: PORT}"),
     r"load_cell\.port = .* is the servo port; the load-cell reader would eat the servos' replies"),
    ("nan fin width", _replace("max_retries: 2", "max_retries: 2\nfin_width_m: .nan"),
     r"fin_width_m = nan m is not allowed; allowed: a finite number in \(0, 10\] m"),
    ("nan link length", _replace("max_retries: 2", "max_retries: 2\nlink_lengths_m: [0.1, .nan, 0.06]"),
     r"link_lengths_m\[1\] = nan m is not allowed"),
    ("nan joint limit", _replace("upper_limit_rad: 1.0472, p_gain: 3000", "upper_limit_rad: .nan, p_gain: 3000"),
     r"joints\[2\] \('joint3'\)\.upper_limit_rad = nan rad is not allowed; allowed: the position-mode range"),
    ("reply timeout zero", _replace("max_retries: 2", "max_retries: 2\nreply_timeout_s: 0"),
     r"reply_timeout_s = 0(\.0)? s is not allowed; allowed: a finite number in \[0\.001, 1\] s"),
    ("realtime action", _replace("max_retries: 2", "max_retries: 2\nrealtime_action: ignore"),
     r"realtime_action = 'ignore' is not allowed; allowed: 'stop'"),
    ("realtime tolerance below budget", _replace("max_retries: 2", "max_retries: 2\nrealtime_tolerance_s: 0.1"),
     r"realtime_tolerance_s = 0.1 must exceed error_budget_s = 0.15"),
    ("baud 28800", _replace("baud: 1000000", "baud: 28800"), r"baud: servo baud rate 28800 is not supported"),
    ("duplicate id", _replace("name: joint3, id: 3", "name: joint3, id: 2"),
     r"joints\[2\] \('joint3'\)\.id = 2: Dynamixel ID used twice"),
    ("gain out of range", _replace("p_gain: 3000", "p_gain: 20000"), r"joints\[2\] \('joint3'\)\.p_gain = 20000 is out of range; allowed: 0–16383"),
    ("operating mode", _replace("max_retries: 2", "max_retries: 2\noperating_mode: 2"), r"operating_mode = 2 is not supported"),
    ("watchdog shorter than the retries", _replace("max_retries: 2", "max_retries: 2\nreply_timeout_s: 0.5"),
     r"bus_watchdog_s = 0.2 must exceed \(max_retries \+ 1\) × reply_timeout_s \+ control_period_s = 1.510 s"),
    # give-up bound: 6 + 2 + 4·3 = 20 waits of T = the 80-byte sync read (17 + 3 × 21 bytes) at
    # 1 Mbaud + 0.3 s = 0.3008 s (6.016 s), + the 0.15 s budget + 2 periods of 0.01 s = 6.186 s
    ("silent bus given up too slowly", _replace("max_retries: 2", "max_retries: 2\nreply_timeout_s: 0.3\nbus_watchdog_s: 2.0"),
     r"a silent servo bus would take up to 6\.19 s to give up on .*more than give_up_max_s = 3\.0 s"),
    ("give-up ceiling zero", _replace("max_retries: 2", "max_retries: 2\ngive_up_max_s: 0"),
     r"give_up_max_s = 0(\.0)? s is not allowed; allowed: a finite number in \(0, 10\] s"),
    ("give-up ceiling above 10 s", _replace("max_retries: 2", "max_retries: 2\ngive_up_max_s: 15"),
     r"give_up_max_s = 15(\.0)? s is not allowed; allowed: a finite number in \(0, 10\] s"),
    ("servo read back too rarely", _replace("health_check_every: 2", "health_check_every: 40"),
     r"each servo would be read back only every 40 × 3 servos × 0\.01 s = 1\.200 s, longer than "
     r"servo_check_max_s = 1\.0 s; allowed: health_check_every ≤ 33"),
    ("shutdown bit unused", _replace("max_retries: 2", "max_retries: 2\nshutdown_bits: 2"),
     r"shutdown_bits = 2 is not allowed; allowed: a sum of the X-series Shutdown bits"),
    ("shutdown without overload", _replace("max_retries: 2", "max_retries: 2\nshutdown_bits: 20"),
     r"shutdown_bits = 20: the rig relies on an overloaded or overheating servo shutting down"),
    ("pwm limit", _replace("max_retries: 2", "max_retries: 2\npwm_limit: 900"),
     r"pwm_limit = 900 is out of range; allowed: 1–885"),
    ("current limit", _replace("max_retries: 2", "max_retries: 2\ncurrent_limit: 0"),
     r"current_limit = 0 is out of range; allowed: 1–1193"),
    ("stall bound", _replace('load_cell: {port: ""}', 'load_cell: {port: "", stall_s: 0}'),
     r"load_cell\.stall_s = 0(\.0)? s is not allowed; allowed: a finite number in \[0\.1, 60\] s"),
    ("stall action", _replace('load_cell: {port: ""}', 'load_cell: {port: "", stall_action: ignore}'),
     r"load_cell\.stall_action = 'ignore' is not allowed; allowed: 'stop' .* or 'flag'"),
    ("jump bound", _replace('load_cell: {port: ""}', 'load_cell: {port: "", max_jump_n: -1}'),
     r"load_cell\.max_jump_n = -1(\.0)? N is not allowed"),
    ("thrust sign", _replace('load_cell: {port: ""}', 'load_cell: {port: "", thrust_sign: 0.5}'),
     r"load_cell\.thrust_sign = 0.5 is not allowed; allowed: 1 or -1"),
]


def _write(tmp_path, text, port):
    path = tmp_path / "rig.yaml"
    path.write_text(text.replace("PORT", port))
    return path


def test_the_good_text_loads(tmp_path):
    rig = load_rig(_write(tmp_path, GOOD.format(port="/dev/ttyUSB7"), "/dev/ttyUSB7"))
    assert rig.ids == [1, 2, 3] and rig.joints[2].d_gain == 250 and rig.port == "/dev/ttyUSB7"


@pytest.mark.parametrize("case,edit,pattern", BAD_TEXT, ids=[c[0] for c in BAD_TEXT])
def test_bad_rig_text_refused_naming_file_and_key(tmp_path, case, edit, pattern):
    path = _write(tmp_path, edit(GOOD.format(port="/dev/ttyUSB7")), "/dev/ttyUSB7")
    with pytest.raises(ValueError) as info:
        load_rig(path)
    message = str(info.value)
    assert message.startswith(f"rig config {path}: "), message
    assert re.search(pattern, message), message
    assert "\n" not in message


def test_missing_file_directory_and_unreadable(tmp_path):
    with pytest.raises(ValueError, match=rf"rig config {tmp_path}/nope\.yaml: file not found"):
        load_rig(tmp_path / "nope.yaml")
    with pytest.raises(ValueError, match=rf"rig config {tmp_path}: is a directory"):
        load_rig(tmp_path)
    binary = tmp_path / "binary.yaml"
    binary.write_bytes(b"\xff\xfe\x00port")
    with pytest.raises(ValueError, match=r"rig config .*binary\.yaml: (cannot be read|not valid YAML)"):
        load_rig(binary)


def test_saved_rig_round_trips(tmp_path):
    rig = make_rig("/dev/ttyUSB3")
    save_rig(rig, tmp_path / "saved.yaml")
    loaded = load_rig(tmp_path / "saved.yaml")
    assert loaded.load_cell.residual_n != loaded.load_cell.residual_n  # NaN, "not measured", kept
    loaded.load_cell.residual_n = rig.load_cell.residual_n = 0.0
    assert loaded == rig


@pytest.mark.parametrize("case,edit,pattern", BAD_TEXT, ids=[c[0] for c in BAD_TEXT])
def test_run_tail_refuses_before_any_motion(tmp_path, capsys, case, edit, pattern):
    with ServoBusEmulator(ids=(1, 2, 3), baud=1_000_000) as emu:
        path = _write(tmp_path, edit(GOOD.format(port=emu.device_path)), emu.device_path)
        out = tmp_path / "runs"
        code = run_tail.main(["--species", "trevally", "--rig", str(path), "--out", str(out), "--duration", "1"])
        assert emu.transactions == 0  # not one packet reached the servos
    assert code == 2 and not out.exists()
    err = capsys.readouterr().err
    assert err.startswith(f"run_tail: refused before any motion: rig config {path}: "), err
    assert re.search(pattern, err), err
