"""The rig configuration: which servos, at what baud, with which limits, gains and
load-cell calibration. A dataclass tree loaded from YAML with Drake's
``yaml_load_typed`` (the default file is ``hw/rig.yaml``).

``load_rig(file)`` refuses, before any motion, with one ValueError naming the file, the
key, the bad value and what is allowed: a file that is missing, a directory or not
YAML; duplicate keys; unknown keys; a value of the wrong type; a missing required key
(``port``, ``baud``, ``joints`` and each joint's ``name``, ``id``, limits and gains
are never defaulted: a wrong default there moves the wrong servo); and every value
``validate_rig`` checks (ranges, finite numbers, the load cell on its own port).
Other keys default to the values in the dataclasses below. ``check_drive(drive, rig)``
refuses a joint trajectory that leaves a joint's limits or exceeds the servo's no-load
speed.
"""

import dataclasses
import math
import os
import pathlib
import typing
from dataclasses import dataclass, field
from typing import List

import numpy as np

import yaml

from fishdrake import servo
from fishdrake.hardware import control_table as ct


@dataclass
class JointConfig:
    """One servo of the tail, base (joint 1) to tip."""

    name: str = "joint1"
    id: int = 1  # Dynamixel ID [0–252]
    lower_limit_rad: float = -1.0472  # relative joint angle [rad] (−60°)
    upper_limit_rad: float = 1.0472  # [rad] (+60°)
    p_gain: int = 800  # Position P Gain, register 84 [0–16383]
    i_gain: int = 0  # Position I Gain, register 82 [0–16383]
    d_gain: int = 0  # Position D Gain, register 80 [0–16383]

    @property
    def gains(self):
        return servo.ServoGains(self.p_gain, self.i_gain, self.d_gain)


@dataclass
class LoadCellConfig:
    """The HX711 + Arduino Uno thrust sensor and its calibration (see loadcell.py)."""

    port: str = ""  # serial device of the Arduino; "" = no load cell
    baud: int = 57600  # the sketch's Serial.begin rate [bit/s]
    offset_counts: float = 0.0  # tare: raw HX711 reading with no load [counts]
    counts_per_newton: float = 0.0  # calibration slope [counts/N]; 0 = not calibrated
    residual_n: float = math.nan  # RMS residual of the calibration fit [N]
    calibration_masses_g: List[float] = field(default_factory=lambda: [4.0, 6.5])  # thesis §4.2
    thrust_sign: float = 1.0  # +1 if forward thrust raises the reading, −1 otherwise
    stall_s: float = 1.0  # no new reading for this long is a stall [s] (10 conversions at 10 SPS)
    stall_action: str = "stop"  # on a stall or a disconnect: "stop" the run (a fault) or "flag" the rows
    max_jump_n: float = 1.0  # a reading this far from the last good one (and not confirmed by the next) is rejected [N]; 0 = off


def _thesis_joints():
    # Thesis Table 3.3 gains (motor 2's D printed as 0).
    gains = [(g.p, g.i, g.d) for g in servo.THESIS_GAINS]
    return [JointConfig(f"joint{k + 1}", k + 1, -1.0472, 1.0472, *gains[k]) for k in range(3)]


@dataclass
class RigConfig:
    """The rig file (``hw/rig.yaml``): the servo port and baud, the joints (ID, name, limits,
    gains), the control period, the bus and real-time tolerances, the shutdown bits and the load
    cell. Each field's unit is in its comment; ``load_rig`` checks every one before anything
    moves."""
    port: str = "/dev/ttyUSB0"  # the U2D2's serial device
    baud: int = 57600  # servo bus rate [bit/s]; the XM430 factory default
    joints: List[JointConfig] = field(default_factory=_thesis_joints)
    operating_mode: int = ct.MODE_POSITION  # register 11: 3 = position control
    control_period_s: float = 0.025  # one sync write + one sync read per period [s] (40 Hz)
    return_delay_time_us: int = 0  # register 9 [µs, multiples of 2, 0–508]
    bus_watchdog_s: float = 0.2  # register 98: servos stop if the host is silent this long [s]; 0 = off
    max_joint_speed_rad_s: float = servo.NO_LOAD_SPEED_RAD_S  # XM430 no-load speed at 12 V [rad/s]
    max_retries: int = 2  # extra attempts per transaction before a cycle counts as failed
    error_budget_s: float = 0.5  # failing cycles tolerated for this long before a fatal fault [s]
    health_check_every: int = 10  # read one servo's Hardware Error Status every this many cycles [1–1000]
    # Read Present Input Voltage (144) in every this many cycles' present read [1–1000]: that
    # cycle bulk-reads the first servo's block on to 144 (18 bytes more for 3 servos). Every
    # cycle (1) at 57600 baud put the loop 37 ms behind real time (p50; 0 ms without), so 10.
    supply_voltage_every: int = 10
    reply_timeout_s: float = 0.034  # wait for a status packet beyond its wire time [s] (SDK: 2×16 ms + 2 ms)
    servo_check_max_s: float = 1.0  # each servo's torque/watchdog/hardware error read back at least this often [s]
    give_up_max_s: float = 3.0  # ceiling on the time to give up on a silent bus (give_up_time_s) [s]; ≤ GIVE_UP_CEILING_S
    shutdown_bits: int = 52  # register 63: errors that shut a servo down (factory 52: overheating, shock, overload)
    pwm_limit: int = 885  # register 36 [0–885, 885 = 100 %] (factory)
    current_limit: int = 1193  # register 38 [0–1193 × 2.69 mA] (factory; used by current-based modes)
    realtime_tolerance_s: float = 1.0  # lateness behind the drive's clock allowed [s]; > error_budget_s
    realtime_action: str = "stop"  # past the tolerance: "stop" the run, or "flag" it degraded
    link_lengths_m: List[float] = field(default_factory=lambda: [0.10752, 0.07756, 0.06746])  # Table 4.1 [m]
    fin_width_m: float = 0.1886  # caudal fin width b, Table 4.1 [m]
    load_cell: LoadCellConfig = field(default_factory=LoadCellConfig)

    @property
    def ids(self):
        return [j.id for j in self.joints]

    @property
    def joint_names(self):
        return [j.name for j in self.joints]

    @property
    def lower_limits_rad(self):
        return np.array([j.lower_limit_rad for j in self.joints])

    @property
    def upper_limits_rad(self):
        return np.array([j.upper_limit_rad for j in self.joints])


# The hard ceiling on give_up_max_s [s] (choice): however a rig file sets its retries and
# timeouts, a frozen bus is given up on, and torque-off tried, within 10 s. For that long
# the servos hold their last goal (their bus watchdog stops them in place) while the host
# does not know; the shipped rig needs 1.57 s.
GIVE_UP_CEILING_S = 10.0

DEFAULT_RIG_FILE = pathlib.Path(__file__).resolve().parents[2] / "hw" / "rig.yaml"
REQUIRED_KEYS = ("port", "baud", "joints")
REQUIRED_JOINT_KEYS = ("name", "id", "lower_limit_rad", "upper_limit_rad", "p_gain", "i_gain", "d_gain")


class _StrictLoader(yaml.SafeLoader):
    """SafeLoader that refuses a mapping with the same key twice."""


def _strict_mapping(loader, node, deep=False):
    seen = {}
    for key_node, _ in node.value:
        key = loader.construct_object(key_node, deep=deep)
        if key in seen:
            raise yaml.constructor.ConstructorError(
                None, None, f"duplicate key {key!r} (first at line {seen[key] + 1})", key_node.start_mark)
        seen[key] = key_node.start_mark.line
    return loader.construct_mapping(node, deep)


_StrictLoader.add_constructor(yaml.resolver.BaseResolver.DEFAULT_MAPPING_TAG, _strict_mapping)


def _type_name(kind):
    return {int: "an integer", float: "a number", str: "a string"}.get(kind, str(kind))


def _check_shape(value, schema, where, source):
    """Walks the parsed YAML against the dataclass ``schema``: unknown keys, missing
    required keys, and value types, each named by its key path."""
    def fail(key, message):
        raise ValueError(f"rig config {source}: {key}: {message}")

    def wrong(key, item, allowed):
        raise ValueError(f"rig config {source}: {key} = {item!r:.60} is not allowed; allowed: {allowed}")

    if not isinstance(value, dict):
        wrong(where or "top level", value, "a mapping of keys to values")
    fields = {f.name: f for f in dataclasses.fields(schema)}
    prefix = f"{where}." if where else ""
    for key in value:
        if key not in fields:
            fail(f"{prefix}{key}", f"unknown key; allowed keys: {', '.join(fields)}")
    required = REQUIRED_KEYS if schema is RigConfig else REQUIRED_JOINT_KEYS if schema is JointConfig else ()
    for key in required:
        if key not in value:
            fail(f"{prefix}{key}", "is required (never defaulted: a default here would drive the wrong "
                                   "device); add it")
    hints = typing.get_type_hints(schema)
    for key, item in value.items():
        kind, path = hints[key], f"{prefix}{key}"
        if dataclasses.is_dataclass(kind):
            _check_shape(item, kind, path, source)
        elif typing.get_origin(kind) in (list, List):
            (element,) = typing.get_args(kind)
            if not isinstance(item, list):
                wrong(path, item, f"a list of "
                                  f"{'joint mappings' if element is JointConfig else _type_name(element) + 's'}")
            for k, entry in enumerate(item):
                if dataclasses.is_dataclass(element):
                    _check_shape(entry, element, f"{path}[{k}]", source)
                elif not _is_type(entry, element):
                    wrong(f"{path}[{k}]", entry, _type_name(element))
        elif not _is_type(item, kind):
            wrong(path, item, _type_name(kind))


def _is_type(value, kind):
    if isinstance(value, bool):
        return False
    if kind is float:
        return isinstance(value, (int, float))
    return isinstance(value, kind)


def load_rig(filename=None, data=None, child_name=None):
    """Loads a RigConfig from a YAML file (default: the shipped hw/rig.yaml) or text,
    and validates it; ValueError (see the module docstring) before anything opens."""
    from pydrake.common.yaml import yaml_load_typed

    from fishdrake.schema_check import check_yaml_bounds, read_yaml_file
    if data is None:
        filename = DEFAULT_RIG_FILE if filename in (None, "") else filename
        path = pathlib.Path(filename)
        source = str(path)
        if not path.exists():
            where = (" (an installed fishdrake has no checkout's hw/ folder: give --rig with a copy of the "
                     "repository's hw/rig.yaml)" if path == DEFAULT_RIG_FILE else "")
            raise ValueError(f"rig config {source}: file not found; give the rig YAML (e.g. hw/rig.yaml){where}")
        if path.is_dir():
            raise ValueError(f"rig config {source}: is a directory, not a rig YAML file")
        try:
            text = read_yaml_file(path, f"rig config {source}")
        except (OSError, UnicodeDecodeError) as error:
            raise ValueError(f"rig config {source}: cannot be read: {error}") from None
    else:
        source, text = "(text)", data
        check_yaml_bounds(text, f"rig config {source}")
    try:
        document = yaml.load(text, Loader=_StrictLoader)
    except yaml.YAMLError as error:
        mark = getattr(error, "problem_mark", None)
        at = f" at line {mark.line + 1}, column {mark.column + 1}" if mark is not None else ""
        problem = getattr(error, "problem", None) or str(error)
        raise ValueError(f"rig config {source}: not valid YAML{at}: {problem}") from None
    if child_name is not None:
        if not isinstance(document, dict) or child_name not in document:
            raise ValueError(f"rig config {source}: has no top-level key {child_name!r}")
        document = document[child_name]
    if document is None:
        raise ValueError(f"rig config {source}: is empty; it needs at least {', '.join(REQUIRED_KEYS)}")
    _check_shape(document, RigConfig, "", source)
    if not document["joints"]:
        raise ValueError(f"rig config {source}: joints: is empty; configure at least one servo")
    try:
        rig = yaml_load_typed(schema=RigConfig, data=yaml.safe_dump(document))
    except RuntimeError as error:
        raise ValueError(f"rig config {source}: {error}") from None
    try:
        validate_rig(rig)
    except ValueError as error:
        raise ValueError(f"rig config {source}: {error}") from None
    return rig


def save_rig(rig, filename):
    """Writes ``rig`` as YAML (every key, so it loads back without defaults)."""
    from pydrake.common.yaml import yaml_dump_typed
    from fishdrake.atomic_io import write_text_atomic
    write_text_atomic(filename, yaml_dump_typed(rig))


# Position-mode angles the encoder can command: pulses 0…4095 around 2048 = 0 rad.
MIN_ANGLE_RAD = float(servo.pulses_to_radians(0))
MAX_ANGLE_RAD = float(servo.pulses_to_radians(4095))


def estimated_cycle_time_s(rig):
    """Wire time of one control cycle: a sync write of N goal positions plus a sync
    read of N × 10 bytes with its N status packets and return delays (10 bits/byte). One
    cycle in ``supply_voltage_every`` reads by bulk read instead, the first servo's block
    reaching on to Present Input Voltage (``supply_read_bytes``: 18 bytes more for 3)."""
    n = len(rig.joints)
    write_bytes = 14 + 5 * n
    read_bytes = (14 + n) + n * (11 + ct.PRESENT_BLOCK_SIZE)
    return (write_bytes + read_bytes) * 10.0 / rig.baud + n * rig.return_delay_time_us * 1e-6


def supply_read_bytes(n):
    """Bytes on the wire of the bulk read that also brings the supply voltage, N servos
    (``device.TailBus``): a 5-byte request per servo, the first servo's block 10 bytes longer."""
    return (10 + 5 * n) + n * (11 + ct.PRESENT_BLOCK_SIZE) + (ct.SUPPLY_BLOCK_SIZE - ct.PRESENT_BLOCK_SIZE)


def servo_check_interval_s(rig):
    """Longest time between two read-backs of one servo's Torque Enable, Bus Watchdog and
    Hardware Error Status: one servo per ``health_check_every`` cycles, round robin."""
    return rig.health_check_every * len(rig.joints) * rig.control_period_s


def give_up_time_s(rig):
    """Worst-case time from the servo bus going silent (every servo) to the run having
    given up: the fault raised and a torque-off write tried on every servo. It counts
    the reply waits ``TailBus`` makes (each at most T = the longest request's wire time
    plus ``reply_timeout_s``): the failing cycle's sync read and its settle's
    max_retries + 2 barriers and one drain (the bus is then silent: no more retries);
    cycles inside ``error_budget_s`` (each a sync read and one barrier), plus the one
    that crosses it; then one ping and one barrier per servo to name the silent ones,
    and one torque-off write and one barrier per servo. Two control periods cover the
    pacing."""
    n = len(rig.joints)
    wire_bytes = max(64, supply_read_bytes(n))
    t = wire_bytes * 10.0 / rig.baud + rig.reply_timeout_s
    first_cycle = (1 + (rig.max_retries + 2) + 1) * t
    return 2 * rig.control_period_s + first_cycle + rig.error_budget_s + 2 * t + 4 * n * t


def _finite(key, value, low, high, unit="", low_open=False, allowed=None):
    """Raises ValueError unless low ≤ value ≤ high (low < value if ``low_open``) and finite."""
    ok = isinstance(value, (int, float)) and math.isfinite(value) and (
        low < value if low_open else low <= value) and value <= high
    if not ok:
        bracket = "(" if low_open else "["
        raise ValueError(f"{key} = {value!r}{unit} is not allowed; allowed: "
                         f"{allowed or f'a finite number in {bracket}{low:g}, {high:g}]{unit}'}")


def _same_device(a, b):
    try:
        return os.path.realpath(a) == os.path.realpath(b)
    except (OSError, ValueError):
        return a == b


def validate_rig(rig):
    """Raises ValueError naming the first bad key, its value and what is allowed: the bus
    (baud, port, joints present), each joint (name, ID, limits, gains), the bus timing
    (mode, return delay, control period, watchdog), the fault handling (retries, health
    checks, shutdown bits, limits, give-up and real-time bounds), the tail's geometry and the
    load cell, in that order."""
    for check in (_check_bus, _check_joints, _check_timing, _check_fault_handling, _check_geometry,
                  _check_load_cell):
        check(rig)
    return rig


def _check_bus(rig):
    """The servo bus: a supported baud rate, a port, at least one joint."""
    if rig.baud not in ct.SUPPORTED_BAUDS:
        hint = (" (28800 is an Arduino rate — the thesis's figure probably belongs to the"
                " load-cell link — not an XM430 rate)") if rig.baud == 28800 else ""
        raise ValueError(
            f"baud: servo baud rate {rig.baud} is not supported{hint}; the XM430-W350 with the "
            f"Python dynamixel_sdk accepts {{{', '.join(str(b) for b in ct.SUPPORTED_BAUDS)}}}")
    if not rig.port:
        raise ValueError("port is empty; give the U2D2 device, e.g. /dev/ttyUSB0")
    if not rig.joints:
        raise ValueError("joints: the rig has no joints; configure at least one servo")


def _check_joints(rig):
    """Each joint: a unique non-empty name, a unique Dynamixel ID, limits inside the
    position-mode range in order, gains in the control table's range."""
    names, ids = set(), set()
    for k, joint in enumerate(rig.joints):
        where = f"joints[{k}] ({joint.name!r})"
        if not joint.name or joint.name in names:
            raise ValueError(f"{where}.name: joint names must be unique and non-empty")
        if not 0 <= joint.id <= 252:
            raise ValueError(f"{where}.id = {joint.id}: Dynamixel ID out of range; allowed: 0–252")
        if joint.id in ids:
            raise ValueError(f"{where}.id = {joint.id}: Dynamixel ID used twice; each joint needs its own ID")
        names.add(joint.name)
        ids.add(joint.id)
        for attr in ("lower_limit_rad", "upper_limit_rad"):
            _finite(f"{where}.{attr}", getattr(joint, attr), MIN_ANGLE_RAD, MAX_ANGLE_RAD, " rad",
                    allowed=f"the position-mode range [{MIN_ANGLE_RAD:.4f}, {MAX_ANGLE_RAD:.4f}] rad "
                            f"(pulses 0–4095)")
        if not joint.lower_limit_rad < joint.upper_limit_rad:
            raise ValueError(f"{where}: lower_limit_rad {joint.lower_limit_rad} must be below "
                             f"upper_limit_rad {joint.upper_limit_rad}")
        for attr in ("p_gain", "i_gain", "d_gain"):
            value = getattr(joint, attr)
            if not 0 <= value <= 16383:
                raise ValueError(f"{where}.{attr} = {value} is out of range; allowed: 0–16383")


def _check_timing(rig):
    """Position mode, the return delay, the control period against one bus cycle and the
    watchdog against the control period."""
    if rig.operating_mode not in (ct.MODE_POSITION,):
        raise ValueError(f"operating_mode = {rig.operating_mode} is not supported; the interface "
                         f"commands positions: use {ct.MODE_POSITION} (Position Control)")
    if not 0 <= rig.return_delay_time_us <= 508:
        raise ValueError(f"return_delay_time_us = {rig.return_delay_time_us} is out of range; allowed: 0–508 µs")
    _finite("control_period_s", rig.control_period_s, 0.0, 1.0, " s", low_open=True)
    if not (math.isfinite(rig.bus_watchdog_s) and (rig.bus_watchdog_s == 0 or 0.02 <= rig.bus_watchdog_s <= 2.54)):
        raise ValueError(f"bus_watchdog_s = {rig.bus_watchdog_s} is out of range; allowed: 0 (off) or 0.02–2.54 s")
    if rig.bus_watchdog_s and rig.bus_watchdog_s <= rig.control_period_s:
        raise ValueError(f"bus_watchdog_s = {rig.bus_watchdog_s} must exceed control_period_s "
                         f"{rig.control_period_s}, or the servos stop between cycles")
    minimum = estimated_cycle_time_s(rig)
    if rig.control_period_s < minimum:
        raise ValueError(
            f"control_period_s = {rig.control_period_s} s is shorter than one bus cycle at "
            f"{rig.baud} baud ({minimum * 1e3:.1f} ms on the wire); allowed: ≥ {minimum:.4f} s")


def _check_fault_handling(rig):
    """Retries, health checks, shutdown bits, PWM/current limits, and the give-up and
    real-time bounds a fault is caught within."""
    _finite("max_joint_speed_rad_s", rig.max_joint_speed_rad_s, 0.0, servo.NO_LOAD_SPEED_RAD_S * 1.2,
            " rad/s", low_open=True)
    if not 0 <= rig.max_retries <= 10:
        raise ValueError(f"max_retries = {rig.max_retries} is out of range; allowed: 0–10 extra attempts")
    _finite("error_budget_s", rig.error_budget_s, 0.0, 10.0, " s")
    if not 1 <= rig.health_check_every <= 1000:
        raise ValueError(f"health_check_every = {rig.health_check_every} is out of range; allowed: 1–1000 "
                         f"cycles (0 would never read Hardware Error Status)")
    if not 1 <= rig.supply_voltage_every <= 1000:
        raise ValueError(f"supply_voltage_every = {rig.supply_voltage_every} is out of range; allowed: 1–1000 cycles")
    _finite("reply_timeout_s", rig.reply_timeout_s, 0.001, 1.0, " s")
    _finite("servo_check_max_s", rig.servo_check_max_s, 0.0, 60.0, " s", low_open=True)
    interval = servo_check_interval_s(rig)
    if interval > rig.servo_check_max_s + 1e-12:
        raise ValueError(f"health_check_every = {rig.health_check_every}: each servo would be read back only every "
                         f"{rig.health_check_every} × {len(rig.joints)} servos × {rig.control_period_s} s = "
                         f"{interval:.3f} s, longer than servo_check_max_s = {rig.servo_check_max_s} s; allowed: "
                         f"health_check_every ≤ "
                         f"{max(1, int(rig.servo_check_max_s / (len(rig.joints) * rig.control_period_s) + 1e-9))}")
    valid_bits = sum(ct.HARDWARE_ERROR_BITS)
    if not (isinstance(rig.shutdown_bits, int) and 0 <= rig.shutdown_bits <= 255
            and not rig.shutdown_bits & ~valid_bits):
        raise ValueError(f"shutdown_bits = {rig.shutdown_bits!r} is not allowed; allowed: a sum of the X-series "
                         f"Shutdown bits {', '.join(f'{b} ({n})' for b, n in ct.HARDWARE_ERROR_BITS.items())} "
                         f"(factory 52)")
    if not (rig.shutdown_bits & ct.HW_OVERLOAD and rig.shutdown_bits & ct.HW_OVERHEATING):
        raise ValueError(f"shutdown_bits = {rig.shutdown_bits}: the rig relies on an overloaded or overheating "
                         f"servo shutting down; allowed: a value including {ct.HW_OVERLOAD} (Overload) and "
                         f"{ct.HW_OVERHEATING} (Overheating), e.g. the factory 52")
    if not 1 <= rig.pwm_limit <= 885:
        raise ValueError(f"pwm_limit = {rig.pwm_limit} is out of range; allowed: 1–885 (885 = 100 %)")
    if not 1 <= rig.current_limit <= 1193:
        raise ValueError(f"current_limit = {rig.current_limit} is out of range; allowed: 1–1193 (× 2.69 mA)")
    silent_s = (rig.max_retries + 1) * rig.reply_timeout_s + rig.control_period_s
    if rig.bus_watchdog_s and rig.bus_watchdog_s <= silent_s:
        raise ValueError(f"bus_watchdog_s = {rig.bus_watchdog_s} must exceed (max_retries + 1) × "
                         f"reply_timeout_s + control_period_s = {silent_s:.3f} s, or one lost reply "
                         f"(the host waiting out its retries) stops the servos")
    _finite("give_up_max_s", rig.give_up_max_s, 0.0, GIVE_UP_CEILING_S, " s", low_open=True)
    give_up = give_up_time_s(rig)
    if give_up > rig.give_up_max_s:
        raise ValueError(f"a silent servo bus would take up to {give_up:.2f} s to give up on (reply_timeout_s "
                         f"{rig.reply_timeout_s} s, max_retries {rig.max_retries}, error_budget_s "
                         f"{rig.error_budget_s} s, {len(rig.joints)} servos at {rig.baud} baud), more than "
                         f"give_up_max_s = {rig.give_up_max_s} s; lower reply_timeout_s, max_retries or "
                         f"error_budget_s" + (f", or raise give_up_max_s (at most {GIVE_UP_CEILING_S:g} s)"
                                              if give_up <= GIVE_UP_CEILING_S else
                                              f" (past the ceiling of {GIVE_UP_CEILING_S:g} s no give_up_max_s "
                                              f"is allowed)"))
    _finite("realtime_tolerance_s", rig.realtime_tolerance_s, 0.0, 60.0, " s", low_open=True)
    if not rig.realtime_tolerance_s > rig.error_budget_s:
        raise ValueError(f"realtime_tolerance_s = {rig.realtime_tolerance_s} must exceed error_budget_s = "
                         f"{rig.error_budget_s}: a bus outage the error budget tolerates leaves the loop "
                         f"that far behind, and should not also stop the run as late")
    if rig.realtime_action not in ("stop", "flag"):
        raise ValueError(f"realtime_action = {rig.realtime_action!r} is not allowed; allowed: "
                         f"'stop' (end the run) or 'flag' (finish, marked degraded)")


def _check_geometry(rig):
    """One link length per joint and a fin width, all positive and finite."""
    if len(rig.link_lengths_m) != len(rig.joints):
        raise ValueError(f"link_lengths_m has {len(rig.link_lengths_m)} entries; the rig has "
                         f"{len(rig.joints)} joints")
    for k, length in enumerate(rig.link_lengths_m):
        _finite(f"link_lengths_m[{k}]", length, 0.0, 10.0, " m", low_open=True)
    _finite("fin_width_m", rig.fin_width_m, 0.0, 10.0, " m", low_open=True)


def _check_load_cell(rig):
    """The load cell's serial rate and port (never the servos'), calibration and fault settings."""
    lc = rig.load_cell
    if lc.port:
        if not 300 <= lc.baud <= 2_000_000:
            raise ValueError(f"load_cell.baud = {lc.baud} is not a serial rate; allowed: 300–2000000 bit/s")
        if _same_device(lc.port, rig.port):
            raise ValueError(f"load_cell.port = {lc.port!r} is the servo port; the load-cell reader "
                             f"would eat the servos' replies. Allowed: the Arduino's own device, or \"\" "
                             f"for none")
    _finite("load_cell.offset_counts", lc.offset_counts, -2.0 ** 24, 2.0 ** 24, " counts")
    _finite("load_cell.counts_per_newton", lc.counts_per_newton, -1e12, 1e12, " counts/N")
    if not (math.isnan(lc.residual_n) or (math.isfinite(lc.residual_n) and lc.residual_n >= 0)):
        raise ValueError(f"load_cell.residual_n = {lc.residual_n} is not allowed; allowed: ≥ 0 N, "
                         f"or .nan (not measured)")
    for k, mass in enumerate(lc.calibration_masses_g):
        _finite(f"load_cell.calibration_masses_g[{k}]", mass, 0.0, 1e5, " g", low_open=True)
    _finite("load_cell.stall_s", lc.stall_s, 0.1, 60.0, " s",
            allowed="a finite number in [0.1, 60] s (the HX711 converts at 10 or 80 SPS)")
    if lc.stall_action not in ("stop", "flag"):
        raise ValueError(f"load_cell.stall_action = {lc.stall_action!r} is not allowed; allowed: 'stop' (a stalled "
                         f"or disconnected load cell ends the run, a fault) or 'flag' (the rows are marked)")
    _finite("load_cell.max_jump_n", lc.max_jump_n, 0.0, 1e4, " N")
    if lc.thrust_sign not in (1.0, -1.0):
        raise ValueError(f"load_cell.thrust_sign = {lc.thrust_sign} is not allowed; allowed: 1 or -1")


def check_drive(drive, rig, samples_per_period=400):
    """Refuses (ValueError) a HarmonicDrive that leaves a joint's limits or exceeds the
    servo speed, naming the joint and the limit. Samples one period finely."""
    if drive.num_joints != len(rig.joints):
        raise ValueError(f"the drive has {drive.num_joints} joints; the rig has {len(rig.joints)}")
    t = np.linspace(0.0, drive.period_s, samples_per_period, endpoint=False)
    return check_joint_trajectory(drive.positions(t), drive.velocities(t), rig)


def check_joint_trajectory(positions_rad, velocities_rad_s, rig):
    """Refuses (ValueError) sampled joint positions (T, N) [rad] and velocities (T, N)
    [rad/s] that leave a joint's limits or exceed ``rig.max_joint_speed_rad_s``."""
    q = np.atleast_2d(np.asarray(positions_rad, dtype=float))
    qd = np.atleast_2d(np.asarray(velocities_rad_s, dtype=float))
    if q.shape[1] != len(rig.joints):
        raise ValueError(f"the trajectory has {q.shape[1]} joints; the rig has {len(rig.joints)}")
    for k, joint in enumerate(rig.joints):
        low, high = q[:, k].min(), q[:, k].max()
        if low < joint.lower_limit_rad - 1e-12 or high > joint.upper_limit_rad + 1e-12:
            raise ValueError(
                f"joint {joint.name!r} (ID {joint.id}) would move over [{low:.4f}, {high:.4f}] rad, "
                f"outside its limits [{joint.lower_limit_rad:.4f}, {joint.upper_limit_rad:.4f}] rad")
        speed = np.abs(qd[:, k]).max()
        if speed > rig.max_joint_speed_rad_s:
            raise ValueError(
                f"joint {joint.name!r} (ID {joint.id}) would need {speed:.3f} rad/s, above the "
                f"servo speed limit {rig.max_joint_speed_rad_s:.3f} rad/s (XM430 no-load speed)")
    return True


def replace(rig, **changes):
    """A copy of ``rig`` with fields changed (dataclasses.replace, revalidated)."""
    return validate_rig(dataclasses.replace(rig, **changes))
