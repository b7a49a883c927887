"""The XM430-W350-T servos of the tail on one bus, in SI units, through ``dynamixel_sdk``.

``TailBus`` is the device layer: it owns the SDK's PortHandler (the transport) and
knows the control table and units; it knows nothing about Drake.

Start-up (``open``), in this order, each write checked and retried:
  1. the baud rate is validated (the XM430 ∩ SDK set; 28800 is refused), the port opened;
  2. every configured ID is pinged and its model number checked (1020);
  3. Torque Enable (64) := 0;
  4. Operating Mode (11) := 3 (position) — this resets the gains, so next:
  5. Position D/I/P Gains (80/82/84) := the rig's (thesis Table 3.3);
  6. Max/Min Position Limit (48/52) := the joint limits in pulses;
  7. Return Delay Time (9);
  8. Bus Watchdog (98) := 0 (clears a trip), then the configured value;
  9. Torque Enable := 1.

Each cycle (``cycle``): one GroupSyncWrite of Goal Position (116, 4 B) — radians to
pulses, 2048 = 0 rad, clamped to the joint limits — and one GroupSyncRead of the
contiguous Present Current (126, 2 B, signed) · Velocity (128, 4 B, signed) · Position
(132, 4 B, signed) block. Every ``health_check_every`` cycles one servo (round robin)
has its Hardware Error Status (70) read with a single READ, because the SDK's sync read
throws away each servo's error byte (reference §0.5).

Faults: a failed transaction is retried up to ``max_retries`` times; a cycle whose
transactions all fail keeps the last measurement, and failing cycles are tolerated for
``error_budget_s`` (DHI's error_timeout_ms idea). Past the budget, on a hardware error,
or if the port itself fails, ``BusFault`` is raised naming the servo(s). ``close()``
(also on Ctrl-C through the context manager) turns torque off, releases the port and
clears the SDK's ``port.is_using`` flag, which an interrupted transaction leaves set.
"""

import time

import numpy as np
from dynamixel_sdk import (COMM_SUCCESS, GroupSyncRead, GroupSyncWrite, PacketHandler,
                           PortHandler)

from fishdrake import servo
from fishdrake.hardware import control_table as ct
from fishdrake.hardware import protocol as p

ADDR_TORQUE_ENABLE = ct.ITEMS["torque_enable"].address
ADDR_OPERATING_MODE = ct.ITEMS["operating_mode"].address
ADDR_GOAL_POSITION = ct.ITEMS["goal_position"].address
ADDR_HARDWARE_ERROR = ct.ITEMS["hardware_error_status"].address


class BusFault(RuntimeError):
    """A fatal bus or servo fault. ``servo_ids`` names the servos involved."""

    def __init__(self, message, servo_ids=()):
        super().__init__(message)
        self.servo_ids = tuple(servo_ids)


def to_signed(value, bits):
    """Two's-complement reading of an unsigned register value (the SDK returns unsigned)."""
    value = int(value) & ((1 << bits) - 1)
    return value - (1 << bits) if value & (1 << (bits - 1)) else value


def goal_pulses(theta_rad, lower_rad, upper_rad):
    """Goal Position values for joint angles, clamped to the limits: (pulses, commanded rad)."""
    theta = np.asarray(theta_rad, dtype=float)
    if not np.all(np.isfinite(theta)):
        raise ValueError(f"desired joint angles {theta.tolist()} contain a non-finite value")
    low = np.ceil(servo.radians_to_pulses(lower_rad) - 1e-9)
    high = np.floor(servo.radians_to_pulses(upper_rad) + 1e-9)
    pulses = np.clip(np.rint(servo.radians_to_pulses(theta)), low, high).astype(int)
    return pulses, servo.pulses_to_radians(pulses)


def decode_present_block(data):
    """(current [A], velocity [rad/s], position [rad]) of one servo's 10-byte block at 126."""
    current = to_signed(p.from_bytes(data[0:2]), 16)
    velocity = to_signed(p.from_bytes(data[2:6]), 32)
    position = to_signed(p.from_bytes(data[6:10]), 32)
    return (current * servo.CURRENT_UNIT_A, velocity * servo.VELOCITY_UNIT_RAD_S,
            float(servo.pulses_to_radians(position)))


def validate_baud(baud):
    if baud not in ct.SUPPORTED_BAUDS:
        hint = (" (28800 is an Arduino Serial rate, not an XM430 one)") if baud == 28800 else ""
        raise ValueError(
            f"servo baud rate {baud!r} is not supported{hint}; allowed: "
            f"{{{', '.join(str(b) for b in ct.SUPPORTED_BAUDS)}}}")


class TailBus:
    """The tail's servos on one port. Angles in rad, velocities in rad/s, currents in A."""

    def __init__(self, port_name, baud, joint_ids, gains, lower_limits_rad, upper_limits_rad,
                 joint_names=None, return_delay_time_us=0, bus_watchdog_s=0.2,
                 operating_mode=ct.MODE_POSITION, max_retries=2, error_budget_s=0.5,
                 health_check_every=10, log=print):
        validate_baud(baud)
        self.port_name = port_name
        self.baud = baud
        self.ids = [int(i) for i in joint_ids]
        self.names = list(joint_names or [f"joint{k + 1}" for k in range(len(self.ids))])
        self.gains = list(gains)
        self.lower = np.asarray(lower_limits_rad, dtype=float)
        self.upper = np.asarray(upper_limits_rad, dtype=float)
        self.return_delay_time_us = return_delay_time_us
        self.bus_watchdog_s = bus_watchdog_s
        self.operating_mode = operating_mode
        self.max_retries = max_retries
        self.error_budget_s = error_budget_s
        self.health_check_every = health_check_every
        self.log = log or (lambda message: None)
        self.port = None
        self.packet_handler = PacketHandler(2.0)
        self.is_open = False
        self.torque_on = False
        n = len(self.ids)
        self.position = np.zeros(n)
        self.velocity = np.zeros(n)
        self.current = np.zeros(n)
        self.commanded = np.zeros(n)
        self.cycles = 0
        self.retries = 0  # extra attempts made, all cycles
        self.failed_cycles = 0
        self._failing_since = None
        self._health_index = 0
        self._sync_write = None
        self._sync_read = None

    @classmethod
    def from_rig(cls, rig, port_name=None, log=print):
        return cls(port_name or rig.port, rig.baud, rig.ids, [j.gains for j in rig.joints],
                   rig.lower_limits_rad, rig.upper_limits_rad, rig.joint_names,
                   rig.return_delay_time_us, rig.bus_watchdog_s, rig.operating_mode,
                   rig.max_retries, rig.error_budget_s, rig.health_check_every, log)

    def label(self, dxl_id):
        return f"servo ID {dxl_id} ({self.names[self.ids.index(dxl_id)]})"

    # start-up -----------------------------------------------------------------
    def open(self):
        """The start-up sequence in the module docstring. On any failure the port is
        released and torque turned off before the exception propagates."""
        try:
            self._open_port()
            for dxl_id in self.ids:
                self._check_model(dxl_id)
            for dxl_id in self.ids:
                self._write(dxl_id, "torque_enable", 0)
            for dxl_id, gains in zip(self.ids, self.gains):
                self._write(dxl_id, "operating_mode", self.operating_mode)
                # after the mode: a mode change resets the gains
                self._write(dxl_id, "position_d_gain", gains.d)
                self._write(dxl_id, "position_i_gain", gains.i)
                self._write(dxl_id, "position_p_gain", gains.p)
            pulses_low, _ = goal_pulses(self.lower, self.lower, self.upper)
            pulses_high, _ = goal_pulses(self.upper, self.lower, self.upper)
            for k, dxl_id in enumerate(self.ids):
                self._write(dxl_id, "max_position_limit", int(pulses_high[k]))
                self._write(dxl_id, "min_position_limit", int(pulses_low[k]))
                self._write(dxl_id, "return_delay_time", int(round(self.return_delay_time_us / 2)))
                self._write(dxl_id, "bus_watchdog", 0)
                self._write(dxl_id, "bus_watchdog",
                            int(round(self.bus_watchdog_s / ct.BUS_WATCHDOG_UNIT_S)))
            for dxl_id in self.ids:
                self._write(dxl_id, "torque_enable", 1)
            self.torque_on = True
            self._sync_write = GroupSyncWrite(self.port, self.packet_handler, ADDR_GOAL_POSITION, 4)
            for dxl_id in self.ids:
                self._sync_write.addParam(dxl_id, [0, 8, 0, 0])
            self._sync_read = GroupSyncRead(self.port, self.packet_handler,
                                            ct.PRESENT_BLOCK_ADDRESS, ct.PRESENT_BLOCK_SIZE)
            for dxl_id in self.ids:
                self._sync_read.addParam(dxl_id)
            if not self._read_state():
                raise BusFault(f"first sync read on {self.port_name} failed", self.ids)
            self.commanded = self.position.copy()  # torque-on holds the present position
            self.log(f"bus {self.port_name} @ {self.baud}: servos {self.ids} in position mode, "
                     f"torque on")
        except BaseException:
            self.close()
            raise
        return self

    def _open_port(self):
        self.port = PortHandler(self.port_name)
        try:
            # setBaudRate opens the port at this rate (openPort() would open at 1 Mbps first).
            if not self.port.setBaudRate(self.baud):
                raise ValueError(f"the SDK refused baud rate {self.baud}")
        except (OSError, Exception) as error:
            if isinstance(error, ValueError):
                raise
            self.port = None
            raise BusFault(f"cannot open servo port {self.port_name!r}: {error}") from None
        self.is_open = True

    def _transact(self, what, function, *args):
        """Runs an SDK call with retries on COMM errors; returns its result tuple.
        Raises BusFault if the port itself fails (e.g. the adapter was unplugged)."""
        attempts = self.max_retries + 1
        for attempt in range(attempts):
            try:
                out = function(*args)
            except (OSError, Exception) as error:
                if isinstance(error, IndexError):
                    # SDK quirk: an error status with no data raises IndexError (reference §0.5)
                    self.port.is_using = False
                    out = None
                else:
                    self.port.is_using = False
                    raise BusFault(f"servo bus {self.port_name} failed during {what}: "
                                   f"{type(error).__name__}: {error}", self.ids) from error
            if out is None:
                continue
            result = out if isinstance(out, int) else out[-2] if len(out) == 3 else out[0]
            if result == COMM_SUCCESS:
                return out
            if attempt + 1 < attempts:
                self.retries += 1
        return out

    def _check_model(self, dxl_id):
        out = self._transact(f"ping of ID {dxl_id}", self.packet_handler.ping, self.port, dxl_id)
        if out is None or out[1] != COMM_SUCCESS:
            reason = self.packet_handler.getTxRxResult(out[1]) if out else "error status"
            raise BusFault(
                f"{self.label(dxl_id)} did not answer ping on {self.port_name} at {self.baud} baud "
                f"({reason}); check the wiring, the servo's ID and its baud rate", [dxl_id])
        model, _, error = out
        if model != ct.MODEL_NUMBER_XM430_W350:
            raise BusFault(f"{self.label(dxl_id)} reports model number {model}; expected "
                           f"{ct.MODEL_NUMBER_XM430_W350} (XM430-W350)", [dxl_id])
        if error & p.ERR_ALERT:
            status = self.read_hardware_error(dxl_id)
            raise BusFault(f"{self.label(dxl_id)} has a hardware error: "
                           f"{', '.join(ct.decode_hardware_error(status)) or 'alert bit set'}; "
                           f"power-cycle or REBOOT it (only a reboot clears it)", [dxl_id])

    def _write(self, dxl_id, item_name, value):
        item = ct.ITEMS[item_name]
        ph = self.packet_handler
        function = {1: ph.write1ByteTxRx, 2: ph.write2ByteTxRx, 4: ph.write4ByteTxRx}[item.size]
        raw = value & ((1 << (8 * item.size)) - 1)
        result, error = self._transact(f"write of {item_name}", function, self.port, dxl_id,
                                       item.address, raw)
        if result != COMM_SUCCESS:
            raise BusFault(f"{self.label(dxl_id)}: writing {item_name} ({item.address}) = {value} "
                           f"failed: {ph.getTxRxResult(result)}", [dxl_id])
        if error:
            raise BusFault(f"{self.label(dxl_id)} refused {item_name} ({item.address}) = {value}: "
                           f"{p.describe_error(error)}", [dxl_id])

    def read_item(self, dxl_id, item_name):
        """(value, error byte) of one control-table item by a single READ (signed items
        sign-converted)."""
        item = ct.ITEMS[item_name]
        ph = self.packet_handler
        function = {1: ph.read1ByteTxRx, 2: ph.read2ByteTxRx, 4: ph.read4ByteTxRx}[item.size]
        out = self._transact(f"read of {item_name}", function, self.port, dxl_id, item.address)
        if out is None or out[1] != COMM_SUCCESS:
            return None, None
        value, _, error = out
        return (to_signed(value, 8 * item.size) if item.signed else value), error

    def read_hardware_error(self, dxl_id):
        value, _ = self.read_item(dxl_id, "hardware_error_status")
        return value or 0

    # control cycle --------------------------------------------------------------
    def cycle(self, theta_desired_rad, now=None):
        """One control period: sync-write the goals, sync-read the state. Returns
        True if fresh measurements were read. Raises BusFault past the error budget."""
        now = time.monotonic() if now is None else now
        pulses, self.commanded = goal_pulses(theta_desired_rad, self.lower, self.upper)
        for dxl_id, value in zip(self.ids, pulses):
            self._sync_write.changeParam(dxl_id, list(p.to_bytes(int(value), 4)))
        self._transact("sync write", self._sync_write.txPacket)
        fresh = self._read_state()
        self.cycles += 1
        if fresh:
            self._failing_since = None
        else:
            self.failed_cycles += 1
            if self._failing_since is None:
                self._failing_since = now
            elif now - self._failing_since >= self.error_budget_s:
                self._raise_comm_fault(now - self._failing_since)
        if fresh and self.health_check_every and self.cycles % self.health_check_every == 0:
            self._health_check()
        return fresh

    def _read_state(self):
        result = self._transact("sync read", self._sync_read.txRxPacket)
        if result != COMM_SUCCESS:
            return False
        for k, dxl_id in enumerate(self.ids):
            if not self._sync_read.isAvailable(dxl_id, ct.PRESENT_BLOCK_ADDRESS, ct.PRESENT_BLOCK_SIZE):
                return False
            block = bytes(self._sync_read.data_dict[dxl_id][:ct.PRESENT_BLOCK_SIZE])
            if len(block) < ct.PRESENT_BLOCK_SIZE:
                return False
            self.current[k], self.velocity[k], self.position[k] = decode_present_block(block)
        return True

    def _health_check(self):
        dxl_id = self.ids[self._health_index % len(self.ids)]
        self._health_index += 1
        value, error = self.read_item(dxl_id, "hardware_error_status")
        if value is None:
            return  # a comm failure here is counted by the next cycles
        if value or (error & p.ERR_ALERT):
            labels = ct.decode_hardware_error(value) or ["alert bit set"]
            raise BusFault(f"{self.label(dxl_id)} reports a hardware error: {', '.join(labels)} "
                           f"(Hardware Error Status = 0x{value:02X}); the servo has shut down", [dxl_id])

    def _raise_comm_fault(self, duration):
        silent = []
        for dxl_id in self.ids:
            out = self._transact(f"ping of ID {dxl_id}", self.packet_handler.ping, self.port, dxl_id)
            if out is None or out[1] != COMM_SUCCESS:
                silent.append(dxl_id)
        who = ", ".join(self.label(i) for i in silent) if silent else "no single servo (all answer ping)"
        raise BusFault(f"servo bus {self.port_name}: sync reads failed for {duration:.2f} s "
                       f"(error budget {self.error_budget_s} s); not answering: {who}",
                       silent or self.ids)

    # shut-down --------------------------------------------------------------------
    def close(self):
        """Torque off on every servo (best effort), port released, ``is_using`` cleared.
        Returns the IDs whose torque-off was acknowledged. Safe to call twice."""
        acknowledged = []
        if self.port is None:
            return acknowledged
        self.port.is_using = False  # an interrupted transaction leaves it set (DSDK #247)
        if self.is_open:
            for dxl_id in self.ids:
                try:
                    result, _ = self.packet_handler.write1ByteTxRx(self.port, dxl_id, ADDR_TORQUE_ENABLE, 0)
                    if result == COMM_SUCCESS:
                        acknowledged.append(dxl_id)
                except Exception:
                    pass
                finally:
                    self.port.is_using = False
            try:
                self.port.closePort()
            except Exception:
                pass
        self.port.is_using = False
        self.is_open = False
        self.torque_on = False
        missing = [i for i in self.ids if i not in acknowledged]
        if missing:
            self.log(f"bus {self.port_name} released; torque-off NOT acknowledged by "
                     f"{', '.join(self.label(i) for i in missing)} — their bus watchdog "
                     f"({self.bus_watchdog_s} s) stops them")
        else:
            self.log(f"bus {self.port_name} released; torque off on servos {acknowledged}")
        return acknowledged

    def __enter__(self):
        return self.open() if not self.is_open else self

    def __exit__(self, *exc):
        self.close()
