"""The rig configuration: which servos, at what baud, with which limits, gains and
load-cell calibration. A dataclass tree loaded from YAML with Drake's
``yaml_load_typed`` (the default file is ``hw/rig.yaml``).

``validate_rig(rig)`` runs before any motion and raises ValueError naming the bad value
and the allowed range; ``check_drive(drive, rig)`` refuses a joint trajectory that
leaves a joint's limits or exceeds the servo's no-load speed.
"""

import dataclasses
import math
from dataclasses import dataclass, field
from typing import List

import numpy as np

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


def _thesis_joints():
    # Thesis Table 3.3 gains (motor 2's D printed as 0).
    gains = [(g.p, g.i, g.d) for g in servo.THESIS_GAINS]
    return [JointConfig(f"joint{k + 1}", k + 1, -1.0472, 1.0472, *gains[k]) for k in range(3)]


@dataclass
class RigConfig:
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
    health_check_every: int = 10  # read one servo's Hardware Error Status every this many cycles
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


def load_rig(filename=None, data=None, child_name=None):
    """Loads a RigConfig from a YAML file (or text) and validates it."""
    from pydrake.common.yaml import yaml_load_typed
    try:
        rig = yaml_load_typed(schema=RigConfig, filename=filename, data=data, child_name=child_name)
    except RuntimeError as error:
        raise ValueError(f"rig config {filename or 'text'}: {error}") from None
    validate_rig(rig)
    return rig


def save_rig(rig, filename):
    """Writes ``rig`` as YAML (e.g. after a load-cell calibration)."""
    from pydrake.common.yaml import yaml_dump_typed
    with open(filename, "w") as f:
        f.write(yaml_dump_typed(rig))


# Position-mode angles the encoder can command: pulses 0…4095 around 2048 = 0 rad.
MIN_ANGLE_RAD = float(servo.pulses_to_radians(0))
MAX_ANGLE_RAD = float(servo.pulses_to_radians(4095))


def estimated_cycle_time_s(rig):
    """Wire time of one control cycle: a sync write of N goal positions plus a sync
    read of N × 10 bytes with its N status packets and return delays (10 bits/byte)."""
    n = len(rig.joints)
    write_bytes = 14 + 5 * n
    read_bytes = (14 + n) + n * (11 + ct.PRESENT_BLOCK_SIZE)
    return (write_bytes + read_bytes) * 10.0 / rig.baud + n * rig.return_delay_time_us * 1e-6


def validate_rig(rig):
    """Raises ValueError naming the first bad value and what is allowed."""
    if rig.baud not in ct.SUPPORTED_BAUDS:
        hint = (" (28800 is an Arduino rate — the thesis's figure probably belongs to the"
                " load-cell link — not an XM430 rate)") if rig.baud == 28800 else ""
        raise ValueError(
            f"servo baud rate {rig.baud} is not supported{hint}; the XM430-W350 with the "
            f"Python dynamixel_sdk accepts {{{', '.join(str(b) for b in ct.SUPPORTED_BAUDS)}}}")
    if not rig.port:
        raise ValueError("rig port is empty; give the U2D2 device, e.g. /dev/ttyUSB0")
    if not rig.joints:
        raise ValueError("rig has no joints; configure at least one servo")
    names, ids = set(), set()
    for k, joint in enumerate(rig.joints):
        where = f"joint {joint.name!r} (entry {k + 1})"
        if not joint.name or joint.name in names:
            raise ValueError(f"{where}: joint names must be unique and non-empty")
        if not 0 <= joint.id <= 252:
            raise ValueError(f"{where}: Dynamixel ID {joint.id} is out of range 0–252")
        if joint.id in ids:
            raise ValueError(f"{where}: Dynamixel ID {joint.id} is used twice; each joint needs its own ID")
        names.add(joint.name)
        ids.add(joint.id)
        for attr in ("lower_limit_rad", "upper_limit_rad"):
            value = getattr(joint, attr)
            if not MIN_ANGLE_RAD <= value <= MAX_ANGLE_RAD:
                raise ValueError(
                    f"{where}: {attr} = {value!r} rad is outside the position-mode range "
                    f"[{MIN_ANGLE_RAD:.4f}, {MAX_ANGLE_RAD:.4f}] rad (pulses 0–4095)")
        if not joint.lower_limit_rad < joint.upper_limit_rad:
            raise ValueError(f"{where}: lower_limit_rad {joint.lower_limit_rad} must be below "
                             f"upper_limit_rad {joint.upper_limit_rad}")
        joint.gains  # ServoGains raises for a gain outside 0–16383
    if rig.operating_mode not in (ct.MODE_POSITION,):
        raise ValueError(f"operating_mode {rig.operating_mode} is not supported; the interface "
                         f"commands positions: use {ct.MODE_POSITION} (Position Control)")
    if not 0 <= rig.return_delay_time_us <= 508:
        raise ValueError(f"return_delay_time_us {rig.return_delay_time_us} is out of range 0–508 µs")
    if rig.bus_watchdog_s != 0 and not 0.02 <= rig.bus_watchdog_s <= 127 * 0.02:
        raise ValueError(f"bus_watchdog_s {rig.bus_watchdog_s} is out of range: 0 (off) or 0.02–2.54 s")
    if rig.bus_watchdog_s and rig.bus_watchdog_s <= rig.control_period_s:
        raise ValueError(f"bus_watchdog_s {rig.bus_watchdog_s} must exceed control_period_s "
                         f"{rig.control_period_s}, or the servos stop between cycles")
    if not rig.control_period_s > 0:
        raise ValueError(f"control_period_s {rig.control_period_s} must be > 0 s")
    minimum = estimated_cycle_time_s(rig)
    if rig.control_period_s < minimum:
        raise ValueError(
            f"control_period_s {rig.control_period_s} s is shorter than one bus cycle at "
            f"{rig.baud} baud ({minimum * 1e3:.1f} ms on the wire); allowed: ≥ {minimum:.4f} s")
    if not 0 < rig.max_joint_speed_rad_s <= servo.NO_LOAD_SPEED_RAD_S * 1.2:
        raise ValueError(f"max_joint_speed_rad_s {rig.max_joint_speed_rad_s} must be in "
                         f"(0, {servo.NO_LOAD_SPEED_RAD_S * 1.2:.2f}] rad/s")
    if rig.max_retries < 0 or rig.error_budget_s < 0 or rig.health_check_every < 0:
        raise ValueError("max_retries, error_budget_s and health_check_every must be ≥ 0")
    if len(rig.link_lengths_m) != len(rig.joints):
        raise ValueError(f"link_lengths_m has {len(rig.link_lengths_m)} entries; the rig has "
                         f"{len(rig.joints)} joints")
    lc = rig.load_cell
    if lc.port and lc.baud <= 0:
        raise ValueError(f"load_cell.baud {lc.baud} must be a positive serial rate")
    return rig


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
