"""The XM430-W350-T servos of the tail on one bus, in SI units, through ``dynamixel_sdk``.

``TailBus`` is the device layer: it owns the SDK's PortHandler (the transport) and
knows the control table and units; it knows nothing about Drake. Packets are framed,
stuffed, CRC-checked and parsed by the SDK's ``PacketHandler`` (``txPacket``,
``rxPacket``); which reply belongs to which request is decided here (see "Replies").

Start-up (``open``), in this order, each write checked and retried:
  1. the baud rate is validated (the XM430 ∩ SDK set; 28800 is refused), the port
     locked (``portlock``: a second process is refused, naming the holder, before any
     byte is sent) and opened;
  2. every configured ID is pinged and its model number checked (1020), and its status
     block read: a Status Return Level below 2 (the servo would not answer writes) is
     set back to 2 first;
  3. Torque Enable (64) := 0;
  4. Operating Mode (11) := 3 (position) — this resets the gains, so next:
  5. Position D/I/P Gains (80/82/84) := the rig's (thesis Table 3.3);
  6. Max/Min Position Limit (48/52) := the joint limits in pulses; Shutdown (63), PWM
     Limit (36) and Current Limit (38) := the rig's (``shutdown_bits``, ``pwm_limit``,
     ``current_limit``);
  7. Return Delay Time (9);
  8. Bus Watchdog (98) := 0 (clears a trip);
  9. ``enable_torque``: Bus Watchdog := its configured value — armed *before* torque
     goes on, so no moment has torque without a watchdog — then Torque Enable := 1 on
     each servo, one sync read, and each servo's Torque Enable read back (a servo that
     did not take it is a fault). ``open(torque=True)`` does it at once; by default the
     first ``cycle`` does it, so that whatever the host does between ``open`` and the
     control loop (building a diagram takes seconds on a busy machine) cannot trip the
     armed watchdog. A run script calls it itself just before its first cycle.

Each cycle (``cycle``): one sync write of Goal Position (116, 4 B) — radians to pulses,
2048 = 0 rad, clamped to the joint limits — and one bulk read of the contiguous Present
Current (126, 2 B, signed) · Velocity (128, 4 B, signed) · Position (132, 4 B, signed)
block of every servo; every ``supply_voltage_every`` cycles that read is a bulk read whose
first block reaches on to Present Input Voltage (144, 2 B, 0.1 V; ``supply_voltage_v``,
held between): the servos share one supply, so one reading gives the voltage behind
every servo's current, at 18 bytes more on the wire for 3 servos, not a round trip.
Every ``health_check_every`` cycles one servo (round robin) has its status block
(Shutdown 63 … Hardware Error Status 70, one 8-byte READ) and its Bus Watchdog (98)
read, so each servo is checked at least every ``health_check_every`` × N cycles
(``rig.servo_check_interval_s``). A servo found limp is a ``ServoLimp`` fault naming it:
Torque Enable reading 0 (dropped torque), or a Bus Watchdog reading 0 after it was
armed (its RAM went back to defaults: a reboot or brown-out, which also drops torque).
A tripped watchdog (−1) means the servo stopped and ignores goal writes, also a fault.
A cycle that starts more than ``bus_watchdog_s`` after the previous one (the host was
held up: a stopped process, a swapped-out machine) reads every servo back this way
before it sends a goal, so a watchdog that tripped meanwhile is the fault of the first
row after the hold-up, not of a row a whole check interval later.
``verified_at[id]`` is the host time of each servo's last check that found it holding,
``verified_cycle[id]`` the value of ``cycles`` then.

Replies. The bus carries no sequence numbers, so a reply that arrives after its
request timed out would otherwise be taken as the answer to the next request with the
same ID (one request old, or of another length: a 10-byte block read as a 1-byte error
status). So:

- every status packet is checked for the expected ID and parameter count (the SDK
  checks neither); anything else is discarded and counted in ``stale_replies``;
- after a failed attempt, and before the next request, ``_settle`` sends a barrier: a
  READ of the model-number area whose length cycles through 4–7 bytes (no other
  request here has those lengths) to a servo that answered lately, and waits for its
  reply. Servos answer in bus order, so once the barrier's reply is in, every reply
  still owed has arrived and been discarded — synchronised on the bus itself, not on
  a guessed delay. Only if no servo answers a barrier does it fall back to waiting out
  one reply timeout;
- the Alert bit (0x80) of every status packet's error byte is watched, including the
  sync read's (the SDK's GroupSyncRead drops it), so a shut-down servo is noticed on
  the cycle it happens; a hardware error is declared fatal only after two fresh,
  matched READs of Hardware Error Status agree on a non-zero value.

Waiting for a reply blocks in ``select`` on the port instead of busy-polling, which
leaves the CPU (and, against the emulator, the GIL) to the rest of the process.

Faults: a failed transaction is retried up to ``max_retries`` times; a cycle whose
reads all fail keeps the last measurement (``fresh`` False), and failing cycles are
tolerated for ``error_budget_s`` (DHI's error_timeout_ms idea). Past the budget, on a
confirmed hardware error, or if the port itself fails, ``BusFault`` is raised naming
the servo(s). A silent bus is given up on in bounded time: once a settle finds no
servo answering, the bus counts as silent, and until a reply comes again each request
gets one attempt (no retries) and each settle one barrier, so the time from silence to
the fault and the torque-off attempts is bounded by ``rig.give_up_time_s``. ``close()`` turns torque off on every servo (each write acknowledged or
reported as not), releases the port and clears the SDK's ``port.is_using`` flag, which
an interrupted transaction leaves set. It holds SIGINT/SIGTERM/SIGHUP back while it
works, is safe to call again after an interruption (it finishes the servos not yet
acknowledged), and runs at interpreter exit for a bus left open.
"""

import atexit
import select
import time

import numpy as np
from dynamixel_sdk import COMM_RX_TIMEOUT, COMM_SUCCESS, COMM_TX_FAIL, PacketHandler, PortHandler

from fishdrake import servo
from fishdrake.hardware import control_table as ct
from fishdrake.hardware import protocol as p
from fishdrake.hardware.portlock import PortLock
from fishdrake.hardware.shutdown import deferred_signals

ADDR_TORQUE_ENABLE = ct.ITEMS["torque_enable"].address
ADDR_OPERATING_MODE = ct.ITEMS["operating_mode"].address
ADDR_GOAL_POSITION = ct.ITEMS["goal_position"].address
ADDR_HARDWARE_ERROR = ct.ITEMS["hardware_error_status"].address
SDK_REPLY_TIMEOUT_S = 0.034  # the SDK's allowance beyond wire time: 2 × 16 ms latency timer + 2 ms
_BARRIER_LENGTHS = (4, 5, 6, 7)  # READ lengths used by no other request of this module
_STATUS_OVERHEAD = 11  # header 4, ID, LEN 2, INST, ERR, CRC 2
_INSTRUCTION_OVERHEAD = 10  # header 4, ID, LEN 2, INST, CRC 2
# Status block: Shutdown (63), Torque Enable (64), LED (65), 66–67 (reserved), Status
# Return Level (68), Registered Instruction (69), Hardware Error Status (70). 8 bytes: a
# length no other request of this module uses.
STATUS_BLOCK_ADDRESS = 63
STATUS_BLOCK_SIZE = 8


class BusFault(RuntimeError):
    """A fatal bus or servo fault. ``servo_ids`` names the servos involved; ``kind`` is
    the row flag a run logs for it (``comm``, ``port``, ``hwerror``, ``watchdog``,
    ``limp``, ``config``)."""

    kind = "comm"

    def __init__(self, message, servo_ids=(), kind=None):
        super().__init__(message)
        self.servo_ids = tuple(servo_ids)
        if kind is not None:
            self.kind = kind


class ServoLimp(BusFault):
    """A servo found without torque (dropped torque, or a reboot/brown-out)."""

    kind = "limp"


def decode_status_block(data):
    """{shutdown, torque_enable, status_return_level, hardware_error} of the 8-byte block at 63."""
    return {"shutdown": data[0], "torque_enable": data[1], "status_return_level": data[5],
            "hardware_error": data[7]}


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
    """(current [A], velocity [rad/s], position [rad]) of one servo's block at 126 (its first
    10 bytes; the first servo's goes on to the input voltage)."""
    current = to_signed(p.from_bytes(data[0:2]), 16)
    velocity = to_signed(p.from_bytes(data[2:6]), 32)
    position = to_signed(p.from_bytes(data[6:10]), 32)
    return (current * servo.CURRENT_UNIT_A, velocity * servo.VELOCITY_UNIT_RAD_S,
            float(servo.pulses_to_radians(position)))


def validate_baud(baud):
    """Raises ``ValueError`` naming ``baud`` and the XM430's supported rates unless it is one of
    them (28800 is named as the Arduino's rate)."""
    if baud not in ct.SUPPORTED_BAUDS:
        hint = (" (28800 is an Arduino Serial rate, not an XM430 one)") if baud == 28800 else ""
        raise ValueError(
            f"servo baud rate {baud!r} is not supported{hint}; allowed: "
            f"{{{', '.join(str(b) for b in ct.SUPPORTED_BAUDS)}}}")


def _instruction_packet(dxl_id, instruction, params=b""):
    """The SDK's txpacket list for one instruction (txPacket adds header, stuffing, CRC)."""
    params = list(params)
    packet = [0] * (_INSTRUCTION_OVERHEAD + len(params))
    length = len(params) + 3
    packet[4], packet[5], packet[6], packet[7] = dxl_id, length & 0xFF, length >> 8, instruction
    packet[8:8 + len(params)] = params
    return packet


class TailBus:
    """The tail's servos on one port. Angles in rad, velocities in rad/s, currents in A."""

    def __init__(self, port_name, baud, joint_ids, gains, lower_limits_rad, upper_limits_rad,
                 joint_names=None, return_delay_time_us=0, bus_watchdog_s=0.2,
                 operating_mode=ct.MODE_POSITION, max_retries=2, error_budget_s=0.5,
                 health_check_every=10, log=print, reply_timeout_s=SDK_REPLY_TIMEOUT_S,
                 shutdown_bits=ct.ITEMS["shutdown"].default, pwm_limit=ct.ITEMS["pwm_limit"].default,
                 current_limit=ct.ITEMS["current_limit"].default, supply_voltage_every=1):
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
        self.health_check_every = max(1, int(health_check_every))
        self.supply_voltage_every = max(1, int(supply_voltage_every))
        self.reply_timeout_s = reply_timeout_s
        self.shutdown_bits = int(shutdown_bits)
        self.pwm_limit = int(pwm_limit)
        self.current_limit = int(current_limit)
        self.log = log or (lambda message: None)
        self.lock = PortLock(port_name, "servo port")
        self.verified_at = {}  # id -> host time of the last check that found it holding torque
        self.verified_cycle = {}  # id -> ``cycles`` at that check (0: at torque on)
        self._bus_silent = False  # no servo answered the last settle: no retries until one does
        self.port = None
        self.packet_handler = PacketHandler(2.0)
        self.is_open = False
        self.torque_on = False
        n = len(self.ids)
        self.position = np.zeros(n)
        self.velocity = np.zeros(n)
        self.current = np.zeros(n)
        self.supply_voltage_v = float("nan")  # Present Input Voltage of the first servo [V]
        self.commanded = np.zeros(n)
        self.cycles = 0
        self.retries = 0  # extra attempts made, all cycles
        self.failed_cycles = 0
        self.stale_replies = 0  # status packets discarded: late, or not the one asked for
        self.barriers = 0  # settles after a failed attempt
        self.torque_off_ids = []  # servos whose torque-off write was acknowledged
        self.torque_on_sent = []  # servos a torque-on write was sent to (whether or not it took)
        self.answered_ids = set()  # servos that sent any status packet on this bus
        self._failing_since = None
        self._last_cycle_at = None  # host time of the last cycle (a gap past the watchdog: read back all)
        self.held_up_checks = 0  # cycles that read every servo back after such a gap
        self._health_index = 0
        self._barrier_count = 0
        self._last_answered = None
        self._alerts = set()  # IDs whose status carried the Alert bit, not yet checked
        self._silent = []  # IDs that did not answer the last failed sync read
        self._byte_time_s = 10.0 / baud

    @classmethod
    def from_rig(cls, rig, port_name=None, log=print):
        """A ``TailBus`` for a ``RigConfig``: its port (or ``port_name``), baud, servo IDs, gains,
        limits and bus settings."""
        return cls(port_name or rig.port, rig.baud, rig.ids, [j.gains for j in rig.joints],
                   rig.lower_limits_rad, rig.upper_limits_rad, rig.joint_names,
                   rig.return_delay_time_us, rig.bus_watchdog_s, rig.operating_mode,
                   rig.max_retries, rig.error_budget_s, rig.health_check_every, log,
                   rig.reply_timeout_s, rig.shutdown_bits, rig.pwm_limit, rig.current_limit,
                   rig.supply_voltage_every)

    def label(self, dxl_id):
        """``"servo ID n (joint name)"`` for messages."""
        return f"servo ID {dxl_id} ({self.names[self.ids.index(dxl_id)]})"

    @property
    def failing(self):
        """True while cycles fail inside the error budget."""
        return self._failing_since is not None

    @property
    def torque_off_acknowledged(self):
        """True once every servo has acknowledged its torque-off write."""
        return set(self.torque_off_ids) == set(self.ids)

    # start-up -----------------------------------------------------------------
    def open(self, torque=False):
        """The start-up sequence in the module docstring (steps 1–8, and 9 if ``torque``;
        otherwise ``enable_torque`` or the first ``cycle`` does step 9). On
        any failure torque is turned off and the port released before the exception
        propagates. A port held by another process raises ``PortBusy`` (a ValueError)
        before any byte is sent."""
        self.lock.acquire()
        try:
            self._open_port()
            atexit.register(self.close)
            for dxl_id in self.ids:
                self._check_model(dxl_id)
                self._check_status_return_level(dxl_id)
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
                self._write(dxl_id, "shutdown", self.shutdown_bits)
                self._write(dxl_id, "pwm_limit", self.pwm_limit)
                self._write(dxl_id, "current_limit", self.current_limit)
                self._write(dxl_id, "return_delay_time", int(round(self.return_delay_time_us / 2)))
                self._write(dxl_id, "bus_watchdog", 0)  # clears a trip; armed just before torque on
            self.torque_off_ids = []
            if not self._read_state():
                raise BusFault(f"first sync read on {self.port_name} failed; not answering: "
                               f"{self._who(self._silent)}", self._silent or self.ids)
            self.commanded = self.position.copy()
            if torque:
                self.enable_torque()
        except BaseException:
            self.close()
            raise
        return self

    def enable_torque(self):
        """Step 9 of the start-up: arms the Bus Watchdog, then Torque Enable := 1 on each
        servo, a sync read, and each servo's Torque Enable read back. On any failure
        torque is turned off and the port released before the exception propagates."""
        try:
            if self.bus_watchdog_s:
                for dxl_id in self.ids:
                    self._write(dxl_id, "bus_watchdog", int(round(self.bus_watchdog_s / ct.BUS_WATCHDOG_UNIT_S)))
            for dxl_id in self.ids:
                self.torque_on = True  # from the first torque-on write, close() must undo it
                self.torque_on_sent.append(dxl_id)
                self._write(dxl_id, "torque_enable", 1)
            if not self._read_state():
                raise BusFault(f"first sync read after torque on ({self.port_name}) failed; not answering: "
                               f"{self._who(self._silent)}", self._silent or self.ids)
            self._check_alerts()
            now = time.monotonic()
            for dxl_id in self.ids:
                self._check_holding(dxl_id, now, when="after torque on")
            self.commanded = self.position.copy()  # torque-on holds the present position
            self.log(f"bus {self.port_name} @ {self.baud}: servos {self.ids} in position mode, "
                     f"watchdog {self.bus_watchdog_s} s armed, torque on")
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
        except ValueError:
            raise
        except Exception as error:
            self.port = None
            raise BusFault(f"cannot open servo port {self.port_name!r}: {error}") from None
        self.is_open = True
        self.lock.exclusive()  # TIOCEXCL: no other program can open the bus from now on

    # transactions -------------------------------------------------------------
    def _port_failed(self, what, error):
        self.port.is_using = False
        return BusFault(f"servo bus {self.port_name} failed during {what}: "
                        f"{type(error).__name__}: {error}", self.ids, kind="port")

    def _send(self, packet, what):
        """Transmits one instruction (the SDK clears stale input first). Raises BusFault
        if the port itself fails."""
        self.port.is_using = False
        try:
            result = self.packet_handler.txPacket(self.port, packet)
        except Exception as error:
            raise self._port_failed(what, error) from error
        self.port.is_using = False
        return result

    def _receive(self, dxl_id, n_data, deadline, what):
        """The next status packet from ``dxl_id`` carrying ``n_data`` bytes, before
        ``deadline`` (time.monotonic): (result, error byte, data). Other status packets
        are discarded (``stale_replies``); every packet's Alert bit is noted."""
        ph, port = self.packet_handler, self.port
        try:
            while True:
                # Bytes already waiting are read even past the deadline: a host that was
                # not scheduled in time has not lost the reply.
                if not port.ser.in_waiting:
                    remaining = deadline - time.monotonic()
                    if remaining <= 0:
                        return COMM_RX_TIMEOUT, 0, b""
                    ready, _, _ = select.select([port.ser], [], [], remaining)
                    if not ready:
                        return COMM_RX_TIMEOUT, 0, b""
                # The rest of a packet whose first bytes are in: its wire time at least.
                floor = self._timeout(_STATUS_OVERHEAD + 16) - self.reply_timeout_s + 0.01
                port.setPacketTimeoutMillis(max(deadline - time.monotonic(), floor) * 1e3)
                packet, result = ph.rxPacket(port, False)
                if result != COMM_SUCCESS:
                    return result, 0, b""
                reply_id, error = packet[4], packet[8]
                n = (packet[5] | (packet[6] << 8)) - 4
                self.answered_ids.add(reply_id)
                if error & p.ERR_ALERT and reply_id in self.ids:
                    self._alerts.add(reply_id)
                if reply_id == dxl_id and n == n_data:
                    self._bus_silent = False
                    return COMM_SUCCESS, error, bytes(packet[9:9 + n])
                self.stale_replies += 1
        except Exception as error:
            raise self._port_failed(what, error) from error
        finally:
            port.is_using = False

    def _timeout(self, n_bytes):
        return n_bytes * self._byte_time_s + self.reply_timeout_s

    def _exchange(self, what, dxl_id, instruction, params, n_data):
        """One request to one servo and its matched reply, retried up to ``max_retries``
        times with a settle between: (result, error byte, data)."""
        wire = _INSTRUCTION_OVERHEAD + len(params) + _STATUS_OVERHEAD + n_data
        result = COMM_TX_FAIL
        for attempt in range(self.max_retries + 1):
            if attempt:
                self._settle(what)
                if self._bus_silent:
                    return result, 0, b""  # nobody answers, nothing owed: no retries (bounded give-up)
                self.retries += 1
            result = self._send(_instruction_packet(dxl_id, instruction, params), what)
            if result != COMM_SUCCESS:
                continue
            result, error, data = self._receive(dxl_id, n_data, time.monotonic() + self._timeout(wire), what)
            if result == COMM_SUCCESS:
                self._last_answered = dxl_id
                return result, error, data
        self._settle(what)  # the next request must not meet this one's late reply
        return result, 0, b""

    def _settle(self, what):
        """After a failed attempt: waits until every reply still owed has arrived and
        discards it (the barrier of the module docstring). False if no servo answered."""
        self.barriers += 1
        candidates = ([self._last_answered] if self._last_answered is not None else []) + self.ids
        # On a silent bus one barrier: it notices a servo coming back, and no reply is owed.
        for dxl_id in candidates[:1 if self._bus_silent else self.max_retries + 2]:
            self._barrier_count += 1
            n = _BARRIER_LENGTHS[self._barrier_count % len(_BARRIER_LENGTHS)]
            packet = _instruction_packet(dxl_id, p.READ, p.u16(0) + p.u16(n))
            if self._send(packet, what) != COMM_SUCCESS:
                continue
            deadline = time.monotonic() + self._timeout(_INSTRUCTION_OVERHEAD + 4 + _STATUS_OVERHEAD + n)
            if self._receive(dxl_id, n, deadline, what)[0] == COMM_SUCCESS:
                self._last_answered = dxl_id
                return True
        if self._bus_silent:
            return False
        # Nobody answers: all that can be done is wait out one reply timeout, then drop.
        self._receive(-1, 0, time.monotonic() + self._timeout(64), what)
        self._bus_silent = True
        return False

    def _check_model(self, dxl_id):
        result, error, data = self._exchange(f"ping of ID {dxl_id}", dxl_id, p.PING, b"", 3)
        if result != COMM_SUCCESS:
            raise BusFault(
                f"{self.label(dxl_id)} did not answer ping on {self.port_name} at {self.baud} baud "
                f"({self.packet_handler.getTxRxResult(result)}); check the wiring, the servo's ID "
                f"and its baud rate", [dxl_id])
        model = p.from_bytes(data[0:2])
        if model != ct.MODEL_NUMBER_XM430_W350:
            raise BusFault(f"{self.label(dxl_id)} reports model number {model}; expected "
                           f"{ct.MODEL_NUMBER_XM430_W350} (XM430-W350)", [dxl_id])
        if error & p.ERR_ALERT:
            self._alerts.discard(dxl_id)
            status = self._confirmed_hardware_error(dxl_id)
            if status:
                raise BusFault(f"{self.label(dxl_id)} has a hardware error: "
                               f"{', '.join(ct.decode_hardware_error(status))} (Hardware Error Status "
                               f"= 0x{status:02X}); power-cycle or REBOOT it (only a reboot clears it)",
                               [dxl_id])

    def read_status(self, dxl_id):
        """The servo's status block (``decode_status_block``) by one READ, or None if no
        matching reply came."""
        result, _, data = self._exchange("read of the status block", dxl_id, p.READ,
                                         p.u16(STATUS_BLOCK_ADDRESS) + p.u16(STATUS_BLOCK_SIZE), STATUS_BLOCK_SIZE)
        return decode_status_block(data) if result == COMM_SUCCESS else None

    def _check_status_return_level(self, dxl_id):
        """A Status Return Level below 2 leaves writes unanswered (the SDK cannot know):
        set it back to 2 with a write that expects no status, and check it took."""
        status = self.read_status(dxl_id)
        if status is None or status["status_return_level"] >= 2:
            return
        item = ct.ITEMS["status_return_level"]
        self._send(_instruction_packet(dxl_id, p.WRITE, p.u16(item.address) + bytes((2,))), "status return level")
        time.sleep(self._timeout(_INSTRUCTION_OVERHEAD + 3))
        status = self.read_status(dxl_id)
        if status is None or status["status_return_level"] != 2:
            raise BusFault(f"{self.label(dxl_id)}: Status Return Level is "
                           f"{None if status is None else status['status_return_level']} and could not be set "
                           f"to 2; it would not answer writes", [dxl_id], kind="config")
        self.log(f"{self.label(dxl_id)}: Status Return Level was below 2 (writes unanswered); set to 2")

    def _check_holding(self, dxl_id, now, when="mid-run"):
        """Reads the servo's status block (and Bus Watchdog): raises the hardware-error,
        limp or watchdog fault it shows; records ``verified_at`` if it holds torque. A
        servo that does not answer is left to the error budget."""
        status = self.read_status(dxl_id)
        if status is None:
            return
        if status["hardware_error"]:
            confirmed = self._confirmed_hardware_error(dxl_id)
            if confirmed:
                raise self._hardware_fault(dxl_id, confirmed)
        watchdog = None
        if self.bus_watchdog_s:
            watchdog, _ = self.read_item(dxl_id, "bus_watchdog")
        armed = int(round(self.bus_watchdog_s / ct.BUS_WATCHDOG_UNIT_S))
        rebooted = self.bus_watchdog_s and watchdog == 0
        if not status["torque_enable"] or rebooted:
            why = (f"its Bus Watchdog reads 0 (armed to {armed} at start-up) and Torque Enable reads "
                   f"{status['torque_enable']}: its RAM went back to defaults (a reboot or brown-out)"
                   if rebooted else "Torque Enable reads 0 (torque was switched on at start-up): it dropped torque")
            raise ServoLimp(f"{self.label(dxl_id)} found limp {when}: {why}; the tail no longer follows it",
                            [dxl_id])
        if watchdog == 0xFF:
            raise BusFault(f"{self.label(dxl_id)}: its bus watchdog tripped (Bus Watchdog reads -1): "
                           f"the host sent nothing for more than {self.bus_watchdog_s} s, so the servo "
                           f"stopped and ignores goal positions; check the host's load", [dxl_id],
                           kind="watchdog")
        self.verified_at[dxl_id] = now
        self.verified_cycle[dxl_id] = self.cycles

    def _write(self, dxl_id, item_name, value):
        item = ct.ITEMS[item_name]
        raw = value & ((1 << (8 * item.size)) - 1)
        result, error, _ = self._exchange(f"write of {item_name}", dxl_id, p.WRITE,
                                          p.u16(item.address) + p.to_bytes(raw, item.size), 0)
        if result != COMM_SUCCESS:
            raise BusFault(f"{self.label(dxl_id)}: writing {item_name} ({item.address}) = {value} "
                           f"failed: {self.packet_handler.getTxRxResult(result)}", [dxl_id])
        if error & 0x7F:
            raise BusFault(f"{self.label(dxl_id)} refused {item_name} ({item.address}) = {value}: "
                           f"{p.describe_error(error)}", [dxl_id])

    def read_item(self, dxl_id, item_name):
        """(value, error byte) of one control-table item by a single READ (signed items
        sign-converted); (None, None) if no matching reply came."""
        item = ct.ITEMS[item_name]
        result, error, data = self._exchange(f"read of {item_name}", dxl_id, p.READ,
                                             p.u16(item.address) + p.u16(item.size), item.size)
        if result != COMM_SUCCESS:
            return None, None
        value = p.from_bytes(data)
        return (to_signed(value, 8 * item.size) if item.signed else value), error

    def read_hardware_error(self, dxl_id):
        """The servo's Hardware Error Status byte (0 when none, or when it did not answer)."""
        value, _ = self.read_item(dxl_id, "hardware_error_status")
        return value or 0

    def _confirmed_hardware_error(self, dxl_id):
        """Hardware Error Status if two matched READs agree on a non-zero value, else 0."""
        first, _ = self.read_item(dxl_id, "hardware_error_status")
        if not first:
            return 0
        second, _ = self.read_item(dxl_id, "hardware_error_status")
        return first if second == first else 0

    # control cycle --------------------------------------------------------------
    def cycle(self, theta_desired_rad, now=None):
        """One control period: sync-write the goals, sync-read the state. Returns
        True if fresh measurements were read. Raises BusFault past the error budget or
        on a confirmed hardware error."""
        if not self.torque_on:
            self.enable_torque()  # step 9 of the start-up, right before the first cycle
        now = time.monotonic() if now is None else now
        gap = None if self._last_cycle_at is None else now - self._last_cycle_at
        self._last_cycle_at = now
        if self.bus_watchdog_s and gap is not None and gap > self.bus_watchdog_s:
            # The host was held up past the watchdog: the servos may have stopped and now
            # ignore goals. Every one is read back before a goal is sent.
            self.held_up_checks += 1
            for dxl_id in self.ids:
                self._check_holding(dxl_id, now, when=f"after the host was held up {gap:.2f} s (bus watchdog "
                                                      f"{self.bus_watchdog_s} s)")
        pulses, self.commanded = goal_pulses(theta_desired_rad, self.lower, self.upper)
        params = p.sync_write_params(ADDR_GOAL_POSITION, 4, {i: int(v) for i, v in zip(self.ids, pulses)})
        self._send(_instruction_packet(p.BROADCAST_ID, p.SYNC_WRITE, params), "sync write")
        fresh = self._read_state()
        self.cycles += 1
        if fresh:
            self._failing_since = None
        else:
            self.failed_cycles += 1
            if self._failing_since is None:
                self._failing_since = now
            if now - self._failing_since >= self.error_budget_s:
                self._raise_comm_fault(now - self._failing_since)
        self._check_alerts()
        if fresh and self.cycles % self.health_check_every == 0:
            self._health_check(now)
        return fresh

    def _read_state(self):
        """Bulk read of the present blocks (the first servo's with the input voltage), each
        servo's reply matched; False (and the last measurement kept) if any servo's reply
        is missing after the retries."""
        supply = self.cycles % self.supply_voltage_every == 0
        sizes = {dxl_id: ct.SUPPLY_BLOCK_SIZE if k == 0 and supply else ct.PRESENT_BLOCK_SIZE
                 for k, dxl_id in enumerate(self.ids)}
        if supply:
            instruction = p.BULK_READ
            params = p.bulk_read_params([(i, ct.PRESENT_BLOCK_ADDRESS, sizes[i]) for i in self.ids])
        else:
            instruction = p.SYNC_READ
            params = p.sync_read_params(ct.PRESENT_BLOCK_ADDRESS, ct.PRESENT_BLOCK_SIZE, self.ids)
        wire = _INSTRUCTION_OVERHEAD + len(params) + sum(_STATUS_OVERHEAD + size for size in sizes.values())
        for attempt in range(self.max_retries + 1):
            if attempt:
                self._settle("sync read")
                if self._bus_silent:
                    return False  # settled just now, and nobody answers
                self.retries += 1
            if self._send(_instruction_packet(p.BROADCAST_ID, instruction, params), "sync read") != COMM_SUCCESS:
                continue
            deadline = time.monotonic() + self._timeout(wire)
            blocks = {}
            for dxl_id in self.ids:
                result, error, data = self._receive(dxl_id, sizes[dxl_id], deadline, "sync read")
                if result != COMM_SUCCESS or error & 0x7F:
                    break
                blocks[dxl_id] = data
            if len(blocks) == len(self.ids):
                for k, dxl_id in enumerate(self.ids):
                    self.current[k], self.velocity[k], self.position[k] = decode_present_block(blocks[dxl_id])
                if supply:
                    self.supply_voltage_v = p.from_bytes(blocks[self.ids[0]][-2:]) * ct.INPUT_VOLTAGE_UNIT_V
                self._last_answered = self.ids[-1]
                self._silent = []
                return True
            self._silent = [i for i in self.ids if i not in blocks][:1]
            if blocks:  # the barrier goes to a servo that just answered
                self._last_answered = list(blocks)[-1]
        self._settle("sync read")
        return False

    def _hardware_fault(self, dxl_id, status):
        return BusFault(f"{self.label(dxl_id)} reports a hardware error: "
                        f"{', '.join(ct.decode_hardware_error(status))} (Hardware Error Status = "
                        f"0x{status:02X}, read twice); the servo has shut down", [dxl_id], kind="hwerror")

    def _check_alerts(self):
        """Confirms the hardware error of every servo whose status showed the Alert bit."""
        while self._alerts:
            dxl_id = min(self._alerts)
            self._alerts.discard(dxl_id)
            status = self._confirmed_hardware_error(dxl_id)
            self._alerts.discard(dxl_id)
            if status:
                raise self._hardware_fault(dxl_id, status)
            self.log(f"{self.label(dxl_id)}: Alert bit seen but Hardware Error Status is not "
                     f"confirmed non-zero; not treated as a fault")

    def _health_check(self, now):
        # Round robin. A tripped watchdog (host silent too long) stops the servo and makes
        # it ignore goal writes, and a servo without torque follows nothing; a sync write
        # cannot report either: the tail would stand still while the reads stay fresh.
        dxl_id = self.ids[self._health_index % len(self.ids)]
        self._health_index += 1
        self._check_holding(dxl_id, now)

    def _who(self, ids):
        return ", ".join(self.label(i) for i in ids) if ids else "no single servo (all answer ping)"

    def _raise_comm_fault(self, duration):
        silent = []
        for dxl_id in self.ids:
            if self._exchange(f"ping of ID {dxl_id}", dxl_id, p.PING, b"", 3)[0] != COMM_SUCCESS:
                silent.append(dxl_id)
        raise BusFault(f"servo bus {self.port_name}: sync reads failed for {duration:.2f} s "
                       f"(error budget {self.error_budget_s} s); not answering: {self._who(silent)}",
                       silent or self.ids)

    # shut-down --------------------------------------------------------------------
    def close(self):
        """Torque off on every servo, port released, ``is_using`` cleared. Returns the
        IDs whose torque-off write was acknowledged (also in ``torque_off_ids``). Stop
        signals wait until it is done; calling it again finishes what an interruption
        left (servos not yet acknowledged)."""
        if self.port is None:
            self.lock.release()
            return list(self.torque_off_ids)
        with deferred_signals():
            self.port.is_using = False  # an interrupted transaction leaves it set (DSDK #247)
            if self.is_open:
                for dxl_id in self.ids:
                    if dxl_id in self.torque_off_ids:
                        continue
                    try:
                        result, error, _ = self._exchange("torque off", dxl_id, p.WRITE,
                                                          p.u16(ADDR_TORQUE_ENABLE) + b"\x00", 0)
                    except BusFault:
                        break  # the port itself is gone: nobody else can be reached either
                    if result == COMM_SUCCESS and not error & 0x7F:
                        self.torque_off_ids.append(dxl_id)
                try:
                    self.port.closePort()
                except Exception:
                    pass
                was_open, self.is_open = True, False
            else:
                was_open = False
            self.port.is_using = False
            self.torque_on = False
            atexit.unregister(self.close)
            self.lock.release()
        if was_open:
            self.log(f"bus {self.port_name} released; {self.torque_text()}")
        return list(self.torque_off_ids)

    def torque_states(self):
        """{ID: state} after ``close``: "off" (its torque-off write acknowledged), "not found"
        (no status packet ever came from that ID on this bus: there is no servo there to
        switch off, or it is unpowered, or at another ID or baud), "not switched on" (it
        answered before, no torque-on write was ever sent to it, and it did not acknowledge
        the torque-off: this run left its torque as it found it) or "may be on" (a torque-on
        write was sent and no torque-off was acknowledged)."""
        def state(i):
            if i in self.torque_off_ids:
                return "off"
            if i not in self.answered_ids:
                return "not found"
            return "may be on" if i in self.torque_on_sent else "not switched on"

        return {i: state(i) for i in self.ids}

    def torque_text(self):
        """What ``torque_states`` says, as one sentence (the shutdown and start-up messages)."""
        states = self.torque_states()
        off, untouched, maybe_on, absent = ([i for i, s in states.items() if s == wanted]
                                            for wanted in ("off", "not switched on", "may be on", "not found"))
        parts = []
        if off:
            parts.append(f"torque off on servos {off} (acknowledged)")
        if absent:
            parts.append(f"no reply ever came from {', '.join(self.label(i) for i in absent)} on {self.port_name}: "
                         "nothing to switch off there (check the rig file's ID, the cable and the servo's power)")
        if untouched:
            parts.append(f"torque never switched on by this run on {', '.join(self.label(i) for i in untouched)}"
                         f", which did not acknowledge a torque-off: left as it was before the run")
        if maybe_on:
            parts.append(f"torque-off NOT acknowledged by {', '.join(self.label(i) for i in maybe_on)} after "
                         f"torque on: their torque may still be on (the bus watchdog, {self.bus_watchdog_s} s, "
                         f"only stops them in place); switch off the servo power supply")
        return "; ".join(parts)

    def __enter__(self):
        return self.open() if not self.is_open else self

    def __exit__(self, *exc):
        self.close()
