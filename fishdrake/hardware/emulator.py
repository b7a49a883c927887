"""A Protocol 2.0 servo bus on a pseudo-terminal: XM430-W350-T servos without a rig.

``ServoBusEmulator`` opens a pty, and a thread plays the servos on the master side, so
the real ``dynamixel_sdk`` (or the Dynamixel Wizard) talks to ``emulator.device_path``
as if to a U2D2. It answers PING, READ, WRITE, REG_WRITE, ACTION, SYNC_READ,
SYNC_WRITE, BULK_READ, BULK_WRITE, REBOOT and FACTORY_RESET with status packets carrying
error bytes; other instructions get an Instruction Error (so does ACTION with nothing
registered). The control table holds the XM430 items in ``control_table.py``. Error
numbers as the e-Manual's protocol page defines them: EEPROM writes while torque is on
and writes to read-only or undefined addresses get an Access Error (0x07); a value
outside an item's range (LED 5, Operating Mode 2, a gain of 20000) a Data Range Error
(0x04); a goal beyond its limit register (Goal Position outside Min/Max Position Limit)
a Data Limit Error (0x06); a unicast packet with a bad CRC a CRC Error (0x03). A packet
whose bytes stop arriving before its LEN is complete is dropped after
``packet_gap_s`` (a servo's receive timeout), and the bytes after its header are
searched again, so a corrupt LEN field does not swallow the packets behind it.

Servo model (one per ID, integrated every ``physics_step_s`` in the emulator thread):
the firmware's position PID of ``fishdrake.servo.pid_pwm`` with the gains in the
control table (step input, Profile Velocity 0), clamped by Goal PWM and PWM Limit, then
the torque–speed line ``fishdrake.servo.motor_torque`` driving a joint of inertia J and
viscous damping b:

    J·ω̇ = τ_stall·(PWM/885 − ω/ω_no_load) − b·ω,    θ̇ = ω

with the back-EMF term taken implicitly (it is stiff for small J). Present Current is
``fishdrake.servo.motor_current(τ, ω)`` (the winding's current with the standby draw).
With torque off the motor output is zero and only b acts.

Supply (issue 30): the servos share one bench supply of ``supply_voltage_v`` (12 V) behind
a source resistance ``supply_resistance_ohm`` (0.2 Ω: supply, leads and power hub; a
documented guess, not a measured rig value). Each physics step the supply current is the
servos' draw, Σ (duty·i_winding + i_standby) (an ideal H-bridge draws duty·i; a servo
driven backwards returns some, as ``fishdrake.energy``'s account has it), and every servo's Present Input Voltage (144, 0.1 V)
reads V = V_supply − R_s·I, so a dry run's voltage sags under the tail's current. The default J and b are rough estimates for the thesis tail in water (the
inertia each servo carries outboard of it); they are documented choices, not
identified values.

Timing: each reply is sent when it would finish arriving on a real bus at the
emulator's baud rate — request and reply bytes at 10 bits each, plus the Return Delay
Time (register 9) per status packet, plus an optional USB latency (``usb_latency_s``,
the FTDI latency timer of a U2D2, 16 ms by default on Linux). A pty itself moves bytes
instantly, so without this model every baud rate would look the same.

Bus watchdog (register 98): while torque is on, a servo that hears no instruction for
value × 20 ms stops (Goal Position := Present Position), reads back −1 (0xFF), and
answers goal writes with a Data Range Error until 0 is written.

Status Return Level (register 68, RAM, default 2), as the e-Manual defines it: 0 = a
status packet for PING only, 1 = for PING and READ (and the reads of SYNC_READ and
BULK_READ), 2 = for every instruction. A broadcast never gets a status except for
PING and the reads.

Fault injection (thread-safe; see the methods): dropped replies, corrupt CRCs, late
replies (sent after a delay, holding up the bus behind them as a stalled USB adapter
would), a silent ID, a hardware error (Hardware Error Status bits, torque off, Alert bit on every
status until REBOOT), a servo that reboots by itself (a brown-out: RAM back to
defaults, so torque off and the watchdog 0), a servo that drops torque (Torque Enable
:= 0, as a second program writing it would), and the bus vanishing (the pty closes, as
when a USB adapter is unplugged).
"""

import collections
import os
import select
import termios
import threading
import time
import tty

import numpy as np

from fishdrake import servo
from fishdrake.hardware import control_table as ct
from fishdrake.hardware import protocol as p

# Rough per-joint inertia [kg·m²] and damping [N·m·s/rad] (water drag linearised)
# seen by servos 1..3 of the thesis tail: each carries every link outboard of it.
DEFAULT_INERTIA_KG_M2 = (6.0e-3, 2.0e-3, 6.0e-4)
DEFAULT_DAMPING_NM_S = (0.02, 0.01, 0.005)

# The bench supply behind the bus (module docstring, "Supply").
SUPPLY_VOLTAGE_V = 12.0
SUPPLY_RESISTANCE_OHM = 0.2

_GOAL_ITEMS = range(100, 120)  # Goal PWM … Goal Position, locked by a watchdog trip
_PRESENT_ADDRESSES = {120, 122, 124, 126, 128, 132, 144}  # written from the model when read


class EmulatedServo:
    """One XM430-W350-T: a control table and the servo model in the module docstring."""

    def __init__(self, dxl_id, inertia_kg_m2, damping_nm_s, baud=57600, params=servo.ServoParams()):
        self.inertia = float(inertia_kg_m2)
        self.damping = float(damping_nm_s)
        self.params = params
        self.table = bytearray(ct.TABLE_SIZE)
        self._present = None  # (pwm, current, time) not yet written to the present registers
        self._drive = None
        self._load_defaults(eeprom=True)
        self.set_item("id", dxl_id)
        self.set_item("baud_rate", ct.BAUD_CODES[baud])
        self.theta = 0.0  # [rad], 0 = pulse 2048
        self.omega = 0.0  # [rad/s]
        self.error_integral = 0.0  # [rad·s]
        self.supply_voltage_v = SUPPLY_VOLTAGE_V  # what Present Input Voltage reads [V]
        self.supply_draw_a = params.standby_current_a  # this servo's draw on the supply [A]
        self.silent = False
        self.registered = None  # (address, data) held by REG_WRITE until ACTION
        # (time, θ [rad], ω [rad/s], current [A]) of the last physics steps, for tests
        self.trace = collections.deque(maxlen=5000)
        self.watchdog_tripped = False
        self.last_heard = time.monotonic()
        self._update_present(0.0, 0.0)

    # control table -------------------------------------------------------------
    def _load_defaults(self, eeprom):
        """RAM items to their defaults, and the EEPROM items too if ``eeprom``."""
        for item in ct.ITEMS.values():
            if eeprom or not item.eeprom:
                self.table[item.address:item.address + item.size] = p.to_bytes(item.default, item.size)
        self._drive = None

    def item(self, name):
        """A control-table item's raw value by name (the present-state items brought up to date
        first)."""
        item = ct.ITEMS[name]
        if item.address in _PRESENT_ADDRESSES:
            self.sync_present()
        return p.from_bytes(self.table[item.address:item.address + item.size], item.signed)

    def set_item(self, name, value):
        """Writes a control-table item's raw value by name (the drive is re-read from the table)."""
        item = ct.ITEMS[name]
        self.table[item.address:item.address + item.size] = p.to_bytes(value, item.size)
        self._drive = None

    def sync_present(self):
        """Writes the model's state into the present registers (done lazily, when they
        are read: encoding them at every physics step cost more than the physics)."""
        if self._present is not None:
            pwm, current, now = self._present
            self._present = None
            self._update_present(pwm, current)
            self.set_item("realtime_tick", int(now * 1000) % 32768)

    def _drive_items(self):
        """(goal [rad], gains, PWM cap) the step uses, decoded once per change of the table."""
        if self._drive is None:
            self._drive = (float(servo.pulses_to_radians(self.item("goal_position"))), self.gains(),
                           min(abs(self.item("goal_pwm")), self.item("pwm_limit")))
        return self._drive

    @property
    def id(self):
        return self.table[7]

    @property
    def torque_on(self):
        return self.table[64] == 1

    def error_byte(self, number=0):
        """A status packet's error byte: ``number`` with the alert bit set while a hardware error is
        latched."""
        return number | (p.ERR_ALERT if self.table[70] else 0)

    def read(self, address, size):
        """(error byte, data) for a READ."""
        if size < 1 or address < 0 or address + size > ct.TABLE_SIZE:
            return self.error_byte(p.ERR_ACCESS), b""
        self.sync_present()
        return self.error_byte(), bytes(self.table[address:address + size])

    def check_write(self, address, data):
        """Error number a WRITE of ``data`` at ``address`` earns (0 = accepted)."""
        end = address + len(data)
        a = address
        while a < end:
            item = ct.ITEM_AT.get(a)
            if item is None:
                return p.ERR_ACCESS  # undefined address, or the middle of an item
            if a + item.size > end:
                return p.ERR_DATA_LENGTH
            if not item.writable:
                return p.ERR_ACCESS
            if item.eeprom and self.torque_on:
                return p.ERR_ACCESS  # EEPROM is locked while torque is on
            if self.watchdog_tripped and item.address in _GOAL_ITEMS:
                return p.ERR_DATA_RANGE
            value = p.from_bytes(data[a - address:a - address + item.size], item.signed)
            if item.name == "operating_mode" and value not in ct.OPERATING_MODES:
                return p.ERR_DATA_RANGE
            if item.low is not None and not item.low <= value <= item.high:
                return p.ERR_DATA_RANGE
            limit = self._limit_of(item.name)
            if limit is not None and not limit[0] <= value <= limit[1]:
                return p.ERR_DATA_LIMIT
            a += item.size
        return 0

    def _limit_of(self, name):
        """(low, high) a goal item is held to by its limit register, or None."""
        if name == "goal_position" and self.item("operating_mode") == ct.MODE_POSITION:
            return self.item("min_position_limit"), self.item("max_position_limit")
        for goal, limit in (("goal_pwm", "pwm_limit"), ("goal_current", "current_limit"),
                            ("goal_velocity", "velocity_limit")):
            if name == goal:
                return -self.item(limit), self.item(limit)
        return None

    def register(self, address, data):
        """REG_WRITE: checks the write now, holds it until ACTION; the error byte."""
        number = self.check_write(address, data)
        if number:
            return self.error_byte(number)
        self.registered = (address, bytes(data))
        self.table[69] = 1
        return self.error_byte()

    def action(self):
        """ACTION: applies the registered write; False if none was registered."""
        if self.registered is None:
            return False
        address, data = self.registered
        self.registered = None
        self.table[69] = 0
        for offset, b in enumerate(data):
            self._write_byte(address + offset, b)
        return True

    def write(self, address, data):
        """Applies a WRITE; returns the status error byte."""
        number = self.check_write(address, data)
        if number:
            return self.error_byte(number)
        for offset, b in enumerate(data):
            self._write_byte(address + offset, b)
        return self.error_byte()

    def _write_byte(self, address, value):
        self._drive = None
        if address == 64:
            self.sync_present()
            if value == 1 and self.table[70]:
                return  # a shut-down servo cannot be re-enabled without a REBOOT
            if value == 1 and not self.torque_on:
                # Position mode: torque-on resets the goal to where the horn is.
                self.table[116:120] = self.table[132:136]
                self.error_integral = 0.0
            self.table[64] = value
        elif address == 11:
            self.table[11] = value
            self._reset_for_mode()
        elif address == 98:
            self.table[98] = value
            if value == 0:
                self.watchdog_tripped = False
        else:
            self.table[address] = value

    def _reset_for_mode(self):
        # A mode change resets the gains and profile (e-Manual operating mode note).
        for name in ("velocity_i_gain", "velocity_p_gain", "position_d_gain", "position_i_gain",
                     "position_p_gain", "feedforward_2nd_gain", "feedforward_1st_gain",
                     "profile_acceleration", "profile_velocity"):
            self.set_item(name, ct.ITEMS[name].default)
        self.set_item("goal_pwm", self.item("pwm_limit"))
        self.set_item("goal_current", self.item("current_limit"))

    def reboot(self):
        """REBOOT: RAM back to defaults, hardware error cleared, torque off."""
        self._load_defaults(eeprom=False)
        self.registered = None
        self.watchdog_tripped = False
        self.omega = 0.0
        self.error_integral = 0.0
        self._present = None
        self._update_present(0.0, 0.0)

    def factory_reset(self, option):
        """Protocol 2.0 Factory Reset: 0xFF resets everything, 0x01 keeps the ID, 0x02 keeps the ID
        and the baud."""
        keep_id, keep_baud = self.table[7], self.table[8]
        self._load_defaults(eeprom=True)
        if option in (0x01, 0x02):
            self.table[7] = keep_id
        if option == 0x02:
            self.table[8] = keep_baud
        self.reboot()

    def inject_hardware_error(self, bits):
        """A shutdown: Hardware Error Status := bits, torque off, Alert on every status."""
        self.table[70] = bits
        self.table[64] = 0

    # motion ---------------------------------------------------------------------
    def gains(self):
        """The position P, I and D gains in the servo's control table (Dynamixel units)."""
        return servo.ServoGains(self.item("position_p_gain"), self.item("position_i_gain"),
                                self.item("position_d_gain"))

    def step(self, dt, now):
        """Advances the servo model by ``dt`` [s]; ``now`` is the host clock [s]."""
        watchdog = self.table[98]
        if (self.torque_on and 0 < watchdog <= 127 and not self.watchdog_tripped
                and now - self.last_heard > watchdog * ct.BUS_WATCHDOG_UNIT_S):
            self.watchdog_tripped = True
            self.table[98] = 0xFF  # reads back as −1
            self.sync_present()
            self.table[116:120] = self.table[132:136]  # stop where it is
            self._drive = None
        stall = self.params.stall_torque_nm
        emf = stall / self.params.no_load_speed_rad_s  # back-EMF damping [N·m·s/rad]
        if self.torque_on and self.table[11] in (ct.MODE_POSITION, ct.MODE_EXTENDED_POSITION):
            goal, gains, pwm_cap = self._drive_items()
            error = goal - self.theta
            if gains.i:
                self.error_integral += error * dt
            pwm = float(servo.pid_pwm(error, -self.omega, self.error_integral, [gains], self.params)[0])
            pwm = max(-pwm_cap, min(pwm_cap, pwm))
            drive = float(servo.motor_torque(pwm, 0.0, self.params))
            self.omega = (self.omega + dt / self.inertia * drive) / (1.0 + dt / self.inertia * (self.damping + emf))
            torque = float(servo.motor_torque(pwm, self.omega, self.params))
            current = float(servo.motor_current(torque, self.params, self.omega))
        else:
            pwm = 0.0
            self.omega = self.omega / (1.0 + dt / self.inertia * self.damping)
            current = 0.0
        self.theta += self.omega * dt
        self._present = (pwm, current, now)
        self.trace.append((now, self.theta, self.omega, current))
        standby_share = np.sign(current) * self.params.standby_current_a if current else 0.0
        self.supply_draw_a = pwm / servo.PWM_LIMIT * (current - standby_share) + self.params.standby_current_a

    def _update_present(self, pwm, current):
        pulses = int(round(float(servo.radians_to_pulses(self.theta))))
        velocity = int(round(self.omega / servo.VELOCITY_UNIT_RAD_S))
        self.set_item("present_position", pulses)
        self.set_item("present_velocity", velocity)
        self.set_item("present_current", int(round(current / servo.CURRENT_UNIT_A)))
        self.set_item("present_pwm", int(round(pwm)))
        self.set_item("present_input_voltage", int(round(self.supply_voltage_v / 0.1)))
        self.set_item("moving", int(abs(velocity) > self.item("moving_threshold")))


def close_pty(*fds):
    """Closes the pty's file descriptors, ignoring ones already closed or never opened."""
    for fd in fds:
        if fd is not None:
            try:
                os.close(fd)
            except OSError:
                pass


def open_raw_pty():
    """A pseudo-terminal pair in raw mode: (master fd, slave fd, slave device path).
    The emulators serve the master; the SDK or a reader opens the path like a serial port."""
    master, slave = os.openpty()
    tty.setraw(master)
    tty.setraw(slave)
    return master, slave, os.ttyname(slave)


def answers(servo_, instruction):
    """True if ``servo_``'s Status Return Level (68) sends a status for ``instruction``."""
    level = servo_.table[68]
    if instruction == p.PING:
        return True
    if instruction in (p.READ, p.SYNC_READ, p.BULK_READ):
        return level >= 1
    return level >= 2


class ServoBusEmulator:
    """Servos on one emulated half-duplex bus, reachable at ``device_path``.

    Use as a context manager, or call ``start()`` and ``stop()``. ``ids`` are the servo
    IDs; ``inertia_kg_m2`` and ``damping_nm_s`` give one value per ID (see the module
    docstring for the model and the defaults' meaning).
    """

    def __init__(self, ids=(1, 2, 3), baud=57600, inertia_kg_m2=None, damping_nm_s=None,
                 physics_step_s=1e-3, usb_latency_s=0.0, initial_angles_rad=None, packet_gap_s=0.02,
                 wake_s=None, supply_voltage_v=SUPPLY_VOLTAGE_V, supply_resistance_ohm=SUPPLY_RESISTANCE_OHM):
        if baud not in ct.BAUD_CODES:
            raise ValueError(f"emulator baud {baud!r} is not an XM430 rate; allowed: {sorted(ct.BAUD_CODES)}")
        ids = tuple(ids)
        inertia = inertia_kg_m2 or [DEFAULT_INERTIA_KG_M2[min(k, 2)] for k in range(len(ids))]
        damping = damping_nm_s or [DEFAULT_DAMPING_NM_S[min(k, 2)] for k in range(len(ids))]
        for name, value in (("supply_voltage_v", supply_voltage_v), ("supply_resistance_ohm", supply_resistance_ohm)):
            if not np.isfinite(value) or value < 0 or (name == "supply_voltage_v" and value == 0):
                raise ValueError(f"emulator {name} = {value!r} must be finite and {'> 0' if name == 'supply_voltage_v' else '≥ 0'}")
        self.supply_voltage_v, self.supply_resistance_ohm = float(supply_voltage_v), float(supply_resistance_ohm)
        self.baud = baud
        self.servos = {i: EmulatedServo(i, j, b, baud) for i, j, b in zip(ids, inertia, damping)}
        for k, angle in enumerate(initial_angles_rad or ()):
            self.servos[ids[k]].theta = float(angle)
            self.servos[ids[k]]._update_present(0.0, 0.0)
        self.physics_step_s = physics_step_s
        # With nothing to answer the thread sleeps this long, then catches up on physics in
        # physics_step_s steps (a request or a due reply wakes it at once). Longer than the
        # step, it wakes (and takes the GIL) less often: the model is then up to wake_s stale.
        self.wake_s = physics_step_s if wake_s is None else max(float(wake_s), physics_step_s)
        self.usb_latency_s = usb_latency_s
        self.packet_gap_s = packet_gap_s
        self.lock = threading.RLock()
        self.received = collections.deque(maxlen=4096)  # raw instruction packets, in order
        # (received at, [due time of each reply]) per instruction, on the emulator's clock
        self.schedule = collections.deque(maxlen=4096)
        self.physics_time_s = 0.0  # servo-model time integrated so far (lost catch-up excluded)
        self.writes = collections.deque(maxlen=4096)  # (time, id, address, data) applied
        self.transactions = 0
        self._drop = collections.Counter()  # id (None = any) -> replies to drop
        self._corrupt = collections.Counter()  # id (None = any) -> replies to corrupt
        self._delay = {}  # id (None = any) -> [replies left, delay [s], callback]
        self._holds = []  # [match(packet), release event], one reply each
        self._packet = None  # the instruction being answered
        self.sent = collections.deque(maxlen=4096)  # (time due, id, status bytes) sent
        self._vanish_at = None
        # Tests: True stops the servo model (each horn stays at its θ, set by hand),
        # torque on or not; the present registers still follow θ.
        self.frozen = False
        self._master = self._slave = None
        self._thread = None
        self._running = False
        self.device_path = None
        self.vanished = False

    # lifecycle ------------------------------------------------------------------
    def start(self):
        """Opens the bus's pseudo-terminal (``device_path``) and starts answering packets. Returns
        self."""
        self._master, self._slave, self.device_path = open_raw_pty()
        self._running = True
        self._thread = threading.Thread(target=self._run, name="servo-bus-emulator", daemon=True)
        self._thread.start()
        return self

    def stop(self):
        """Stops answering and closes the pseudo-terminal."""
        self._running = False
        if self._thread is not None:
            self._thread.join(timeout=2.0)
        close_pty(self._master, self._slave)
        self._master = self._slave = None

    def __enter__(self):
        return self.start()

    def __exit__(self, *exc):
        self.stop()

    # fault injection ------------------------------------------------------------
    def drop_replies(self, count=1, dxl_id=None):
        """The next ``count`` status packets (of ``dxl_id``, or of any servo) are not sent."""
        with self.lock:
            self._drop[dxl_id] += count

    def corrupt_replies(self, count=1, dxl_id=None):
        """The next ``count`` status packets are sent with a wrong CRC."""
        with self.lock:
            self._corrupt[dxl_id] += count

    def delay_replies(self, count=1, delay_s=0.2, dxl_id=None, then=None):
        """The next ``count`` status packets (of ``dxl_id``, or of any servo) leave
        ``delay_s`` late, and the bus waits for them (later replies come after). If
        given, ``then()`` runs under the emulator's lock right after each delayed reply
        is built, e.g. to change the servo's state so a test can tell the delayed
        reading from a fresh one."""
        with self.lock:
            self._delay[dxl_id] = [count, float(delay_s), then]

    def hold_replies(self, match):
        """The reply to the next instruction packet for which ``match(packet)`` is true
        is held, and the bus with it, until the returned event is set."""
        release = threading.Event()
        with self.lock:
            self._holds.append([match, release])
        return release

    def set_silent(self, dxl_id, silent=True):
        """A servo that hears but never answers (a cut daisy-chain wire, a wrong ID)."""
        with self.lock:
            self.servos[dxl_id].silent = silent

    def inject_hardware_error(self, dxl_id, bits=ct.HW_OVERLOAD):
        """Servo ``dxl_id`` shuts down with Hardware Error Status ``bits``."""
        with self.lock:
            self.servos[dxl_id].inject_hardware_error(bits)

    def reboot_servo(self, dxl_id):
        """Servo ``dxl_id`` reboots by itself (a brown-out): RAM back to defaults, so
        Torque Enable 0, Bus Watchdog 0, gains and goal at their defaults; EEPROM kept."""
        with self.lock:
            self.servos[dxl_id].reboot()

    def drop_torque(self, dxl_id):
        """Servo ``dxl_id``'s Torque Enable := 0 (nothing else changes)."""
        with self.lock:
            self.servos[dxl_id].table[64] = 0

    def vanish(self, after_s=0.0):
        """The bus disappears (the pty master closes) ``after_s`` seconds from now."""
        with self.lock:
            self._vanish_at = time.monotonic() + after_s

    def table(self, dxl_id, name):
        """Current value of control-table item ``name`` of servo ``dxl_id``."""
        with self.lock:
            return self.servos[dxl_id].item(name)

    def angles_rad(self):
        """The emulated servos' angles [rad], in ID order."""
        with self.lock:
            return np.array([s.theta for s in self.servos.values()])

    def velocities_rad_s(self):
        """The emulated servos' angular velocities [rad/s], in ID order."""
        with self.lock:
            return np.array([s.omega for s in self.servos.values()])

    # bus --------------------------------------------------------------------------
    def _host_baud_matches(self):
        try:
            speed = termios.tcgetattr(self._slave)[4]
        except termios.error:
            return True
        expected = getattr(termios, f"B{self.baud}", None)
        return expected is None or speed == expected

    def _run(self):
        parser = p.PacketParser()
        outbox = []  # (due time, bytes, release event or None)
        last = time.monotonic()
        bus_free_at = last  # half duplex: a request waits until the previous traffic is over
        last_byte_at = last
        while self._running:
            now = time.monotonic()
            # Replies first: the physics must never hold up a due status packet.
            while outbox and outbox[0][0] <= now and (outbox[0][2] is None or outbox[0][2].is_set()):
                _, data, _ = outbox.pop(0)
                try:
                    os.write(self._master, data)
                except OSError:
                    pass
            with self.lock:
                if self._vanish_at is not None and now >= self._vanish_at:
                    self._close_bus()
                    return
            packets = []
            if parser.pending and now - last_byte_at > self.packet_gap_s:
                packets = parser.drop_partial()  # its bytes stopped coming: a receive timeout
                received_at = now
            else:
                timeout = self.wake_s - (now - last) if now - last < self.wake_s else 0.0
                if outbox and (outbox[0][2] is None or outbox[0][2].is_set()):
                    timeout = max(0.0, min(timeout, outbox[0][0] - now))
                try:
                    ready, _, _ = select.select([self._master], [], [], timeout)
                except (OSError, ValueError):
                    return
                if ready:
                    try:
                        data = os.read(self._master, 4096)
                    except OSError:
                        data = b""
                    received_at = last_byte_at = time.monotonic()
                    if data and self._host_baud_matches():  # wrong-baud bytes are noise to a servo
                        packets = parser.feed(data, report_bad_crc=True)
            # Requests before physics: bytes that waited in the pty while this thread was
            # not scheduled were sent by then, and a real servo would have heard them
            # (its watchdog must not trip on the emulator's own lateness).
            for packet, raw in packets:
                if packet is not None and packet.is_status:
                    continue
                with self.lock:
                    self.received.append(raw)
                    self.transactions += 1
                    self._packet = packet
                    replies = self._handle(packet, received_at) if packet is not None else self._crc_error(raw)
                t = max(received_at, bus_free_at) + self._wire_time(len(raw))
                due = []
                self.schedule.append((received_at, due))
                for dxl_id, reply, extra_delay, release in replies:
                    rdt = self.servos[dxl_id].table[9] * ct.RETURN_DELAY_UNIT_S
                    t += rdt + self._wire_time(len(reply)) + extra_delay
                    outbox.append((t + self.usb_latency_s, reply, release))
                    due.append(t + self.usb_latency_s)
                bus_free_at = t
                outbox.sort(key=lambda item: item[0])
            with self.lock:
                # Catch up on physics a few steps at a time, so a busy host (or CPU)
                # delays the servo model, not the bus; far behind, drop the lost time.
                now = time.monotonic()
                steps = min(int((now - last) / self.physics_step_s), 10)
                for _ in range(steps):
                    last += self.physics_step_s
                    self.physics_time_s += self.physics_step_s
                    for s in self.servos.values():
                        if self.frozen:
                            s._update_present(0.0, 0.0)
                        else:
                            s.step(self.physics_step_s, last)
                    self._supply_step()
                if now - last > 0.2:
                    last = now

    def supply_current_a(self):
        """The servos' draw on the shared supply [A] (module docstring, "Supply")."""
        return sum(s.supply_draw_a for s in self.servos.values())

    def _supply_step(self):
        voltage = max(self.supply_voltage_v - self.supply_resistance_ohm * self.supply_current_a(), 0.0)
        for s in self.servos.values():
            s.supply_voltage_v = voltage

    def _crc_error(self, raw):
        """A unicast packet with a bad CRC: that servo answers CRC Error (0x03) (if its
        Status Return Level answers that instruction)."""
        s = self.servos.get(raw[4])
        if s is None or s.silent or (len(raw) > 7 and not answers(s, raw[7])):
            return []
        s.last_heard = time.monotonic()
        status = self._status(s, s.error_byte(p.ERR_CRC))
        return [status] if status is not None else []

    def _wire_time(self, n_bytes):
        return n_bytes * 10.0 / self.baud

    def _close_bus(self):
        self.vanished = True
        self._running = False
        try:
            os.close(self._master)
        except OSError:
            pass
        self._master = None

    def _status(self, servo_, error, params=b""):
        """(id, status bytes, extra delay [s], release event or None) of ``servo_``
        after the drop, corrupt, delay and hold faults; None if dropped."""
        for key in (servo_.id, None):
            if self._drop[key] > 0:
                self._drop[key] -= 1
                return None
        data = bytearray(p.encode_status(servo_.id, error, params))
        for key in (servo_.id, None):
            if self._corrupt[key] > 0:
                self._corrupt[key] -= 1
                data[-1] ^= 0x5A
                break
        delay = 0.0
        for key in (servo_.id, None):
            pending = self._delay.get(key)
            if pending and pending[0] > 0:
                pending[0] -= 1
                delay = pending[1]
                if pending[2] is not None:
                    pending[2]()
                break
        release = None
        for hold in self._holds:
            if self._packet is not None and hold[0](self._packet):
                self._holds.remove(hold)
                release = hold[1]
                break
        return servo_.id, bytes(data), delay, release

    def _handle(self, packet, now):
        """Executes one instruction; returns [(id, status bytes, extra delay, release), …]
        in bus order."""
        inst = packet.instruction
        out = []

        def reply(servo_, error, data=b""):
            if servo_.silent or not answers(servo_, inst):
                return
            status = self._status(servo_, error, data)
            if status is not None:
                out.append(status)

        if packet.id == p.BROADCAST_ID:
            for s in self.servos.values():
                s.last_heard = now
            self._broadcast(inst, packet.params, now, reply)
            return out
        s = self.servos.get(packet.id)
        if s is not None:
            s.last_heard = now
            self._addressed(s, inst, packet.params, now, reply)
        return out

    def _broadcast(self, inst, params, now, reply):
        """A broadcast instruction: PING (every servo answers, in ID order), SYNC and BULK
        READ/WRITE (each servo named in it), REBOOT, ACTION."""
        if inst == p.PING:
            for s in sorted(self.servos.values(), key=lambda s: s.id):
                reply(s, s.error_byte(), p.u16(ct.MODEL_NUMBER_XM430_W350) + bytes((s.table[6],)))
        elif inst in (p.SYNC_READ, p.SYNC_WRITE) and len(params) >= 4:
            address, size = p.from_bytes(params[0:2]), p.from_bytes(params[2:4])
            if inst == p.SYNC_READ:
                for i in params[4:]:
                    if i in self.servos:
                        error, data = self.servos[i].read(address, size)
                        reply(self.servos[i], error, data)
            else:
                body = params[4:]
                for k in range(0, len(body) - size + 1, size + 1):
                    i = body[k]
                    if i in self.servos:
                        self._write(self.servos[i], address, body[k + 1:k + 1 + size], now)
        elif inst in (p.BULK_READ, p.BULK_WRITE):
            k = 0
            while k + 5 <= len(params):
                i, address, size = params[k], p.from_bytes(params[k + 1:k + 3]), p.from_bytes(params[k + 3:k + 5])
                if inst == p.BULK_READ:
                    k += 5
                    if i in self.servos:
                        error, data = self.servos[i].read(address, size)
                        reply(self.servos[i], error, data)
                else:
                    data = params[k + 5:k + 5 + size]
                    k += 5 + size
                    if i in self.servos:
                        self._write(self.servos[i], address, data, now)
        elif inst == p.REBOOT:
            for s in self.servos.values():
                s.reboot()
        elif inst == p.ACTION:
            for s in self.servos.values():
                s.action()

    def _addressed(self, s, inst, params, now, reply):
        """An instruction to servo ``s`` alone, answered with its status packet (an
        Instruction Error for one it does not take)."""
        if inst == p.PING:
            reply(s, s.error_byte(), p.u16(s.item("model_number")) + bytes((s.table[6],)))
        elif inst == p.READ and len(params) == 4:
            error, data = s.read(p.from_bytes(params[0:2]), p.from_bytes(params[2:4]))
            reply(s, error, data)
        elif inst == p.WRITE and len(params) >= 3:
            reply(s, self._write(s, p.from_bytes(params[0:2]), params[2:], now))
        elif inst == p.REG_WRITE and len(params) >= 3:
            reply(s, s.register(p.from_bytes(params[0:2]), bytes(params[2:])))
        elif inst == p.ACTION and not params:
            reply(s, s.error_byte() if s.action() else s.error_byte(p.ERR_INSTRUCTION))
        elif inst == p.REBOOT:
            reply(s, s.error_byte())
            s.reboot()
        elif inst == p.FACTORY_RESET and len(params) == 1:
            if s.torque_on:
                reply(s, s.error_byte(p.ERR_ACCESS))
            else:
                reply(s, s.error_byte())
                s.factory_reset(params[0])
        else:
            reply(s, s.error_byte(p.ERR_INSTRUCTION))

    def _write(self, s, address, data, now):
        error = s.write(address, bytes(data))
        if not error & 0x7F:
            self.writes.append((now, s.id, address, bytes(data)))
        return error
