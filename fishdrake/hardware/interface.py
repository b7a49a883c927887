"""The Drake system that takes the simulated tail's place on the rig.

``HardwareTailInterface`` exports the non-cheat tail-station ports of
``fishdrake.ports`` over a ``TailBus`` (servos) and an optional ``LoadCellReader``.
The bus I/O runs in a periodic discrete update at the rig's control period; outputs
read the discrete state, so evaluating an output never touches the bus.
"""

import math
import time

import numpy as np
from pydrake.systems.framework import EventStatus, LeafSystem

from fishdrake import ports
from fishdrake.hardware.device import BusFault
from fishdrake.hardware.loadcell import LoadCellMonitor


class RealtimeFault(RuntimeError):
    """The control loop fell further behind real time than the rig's tolerance."""

    def __init__(self, message, lateness_s):
        super().__init__(message)
        self.lateness_s = lateness_s


class HardwareTailInterface(LeafSystem):
    """The rig's tail: three XM430 servos on a Dynamixel bus and the thrust load cell.

    .. pydrake_system::

        name: HardwareTailInterface
        input_ports:
        - tail.position
        - tail.flow_velocity
        output_ports:
        - tail.position_commanded
        - tail.position_measured
        - tail.velocity_measured
        - tail.current_measured
        - tail.thrust_measured

    Every ``period_s`` (the rig's control period) the update sends ``tail.position`` (N,
    rad) as goal positions — clamped to the joint limits, the clamped value appearing on
    ``tail.position_commanded`` — and reads present position [rad], velocity [rad/s] and
    current [A] back; ``tail.thrust_measured`` (1, N) is the newest load-cell sample, or
    NaN without a load cell. Outputs hold the values of the last update (zero-order hold,
    one period of latency, as on the rig). ``tail.flow_velocity`` (2, m/s) is accepted for
    port compatibility with the simulated station and ignored (the tank is still); it
    may be left unconnected. ``tail.position`` must be connected.

    The bus must be opened (``bus.open()``, the start-up sequence) before the simulation
    starts; the system never opens or closes it. Run in real time with
    ``Simulator.set_target_realtime_rate(1.0)`` (see ``MakeRealtimeSimulator``).
    ``sample_listener(record)``, if given, is called after every update with a dict of
    the sample, so a run script can log each one as it is measured.

    Faults in the data: each record carries ``cell_age`` (the load-cell reading's age
    [s], NaN without one) and ``flags`` (a list: the load cell's ``CELL_FLAGS``, and
    for a bus fault its ``kind`` with the servo's joint name, e.g. ``limp:joint2``). A
    ``BusFault`` or a stopping ``LoadCellFault`` is raised after its cycle's record was
    passed to the listener, so the row that found it is in the log; a BusFault gets
    ``t_s`` (the simulated time of that cycle) and, for a servo, ``verified_t_s`` (when
    a check last found it holding torque). ``load_cell`` is a ``LoadCellReader`` or a
    ``LoadCellMonitor`` (a reader is monitored without a stall bound).

    Real time: each update measures its lateness, the host time elapsed since the first
    update minus the simulated time elapsed (how far the rig runs behind the drive's
    clock), and passes it to the listener as ``lateness``. With ``realtime_tolerance_s``
    set, an update later than that raises ``RealtimeFault`` if ``realtime_action`` is
    "stop"; with "flag" the run goes on and ``late_updates`` counts such updates. While the bus is
    failing (inside its error budget) lateness is not judged: the budget decides, and
    its BusFault names the servo. Without a tolerance (the default) lateness is only
    measured.
    """

    def __init__(self, bus, load_cell=None, period_s=0.02, sample_listener=None,
                 realtime_tolerance_s=None, realtime_action="stop"):
        super().__init__()
        if realtime_action not in ("stop", "flag"):
            raise ValueError(f"realtime_action {realtime_action!r}: allowed 'stop' or 'flag'")
        self.bus = bus
        if load_cell is not None and not isinstance(load_cell, LoadCellMonitor):
            load_cell = LoadCellMonitor(load_cell, stall_s=None)
        self.load_cell = load_cell
        self.period_s = float(period_s)
        self.sample_listener = sample_listener
        self.realtime_tolerance_s = realtime_tolerance_s
        self.realtime_action = realtime_action
        self.late_updates = 0
        self.max_lateness_s = 0.0
        self._start = None  # (host time, simulated time) of the first update
        n = len(bus.ids)
        self.num_joints = n
        self._desired = self.DeclareVectorInputPort(ports.POSITION, n)
        self.DeclareVectorInputPort(ports.FLOW_VELOCITY, 2)
        # state = [commanded (N), position (N), velocity (N), current (N), thrust (1)]
        initial = np.concatenate([bus.commanded, bus.position, bus.velocity, bus.current, [math.nan]])
        self._state = self.DeclareDiscreteState(initial)
        for k, name in enumerate((ports.POSITION_COMMANDED, ports.POSITION_MEASURED,
                                  ports.VELOCITY_MEASURED, ports.CURRENT_MEASURED)):
            self.DeclareVectorOutputPort(name, n, self._make_output(k * n, n),
                                         prerequisites_of_calc={self.xd_ticket()})
        self.DeclareVectorOutputPort(ports.THRUST_MEASURED, 1, self._make_output(4 * n, 1),
                                     prerequisites_of_calc={self.xd_ticket()})
        self.DeclarePeriodicDiscreteUpdateEvent(self.period_s, 0.0, self._update)

    def _make_output(self, start, size):
        def calc(context, output):
            output.SetFromVector(context.get_discrete_state(self._state).value()[start:start + size])
        return calc

    def _update(self, context, discrete_state):
        host = time.monotonic()
        if self._start is None:
            self._start = (host, context.get_time())
        lateness = (host - self._start[0]) - (context.get_time() - self._start[1])
        self.max_lateness_s = max(self.max_lateness_s, lateness)
        tolerance = self.realtime_tolerance_s
        # During a bus outage the error budget decides (a BusFault names the servo).
        if tolerance is not None and lateness > tolerance and not self.bus.failing:
            self.late_updates += 1
            if self.realtime_action == "stop":
                raise RealtimeFault(
                    f"the control loop fell {lateness:.3f} s behind real time at t = {context.get_time():.3f} s "
                    f"(tolerance {tolerance} s): the rig would be driven slower than the drive's frequency",
                    lateness)
        desired = self._desired.Eval(context)
        bus = self.bus
        flags, fault, fresh = [], None, False
        try:
            fresh = bus.cycle(desired, now=host)
        except BusFault as error:
            fault = error
            fault.t_s = context.get_time()
            names = [bus.names[bus.ids.index(i)] for i in fault.servo_ids if i in bus.ids]
            flags.append(fault.kind + (":" + "+".join(names) if len(names) == 1 else ""))
            if len(names) == 1 and fault.servo_ids[0] in bus.verified_cycle:
                # one update per cycle, one period apart; 0 = the time torque went on
                cycles_since = bus.cycles - bus.verified_cycle[fault.servo_ids[0]]
                fault.verified_t_s = max(0.0, fault.t_s - cycles_since * self.period_s)
        thrust, cell_age = math.nan, math.nan
        if self.load_cell is not None:
            thrust, cell_age, cell_flags = self.load_cell.sample(time.monotonic())
            flags += cell_flags
            fault = fault or self.load_cell.pending_fault
        discrete_state.get_mutable_vector(self._state).SetFromVector(
            np.concatenate([bus.commanded, bus.position, bus.velocity, bus.current, [thrust]]))
        if self.sample_listener is not None:
            self.sample_listener({
                "t": context.get_time(), "host_time": host, "lateness": lateness, "fresh": bool(fresh),
                "desired": np.array(desired), "commanded": bus.commanded.copy(),
                "position": bus.position.copy(), "velocity": bus.velocity.copy(),
                "current": bus.current.copy(), "supply_voltage": getattr(bus, "supply_voltage_v", math.nan),
                "thrust": thrust, "cell_age": cell_age, "flags": flags,
            })
        if fault is not None:
            raise fault
        return EventStatus.Succeeded()


def MakeRealtimeSimulator(diagram, realtime_rate=1.0):
    """A Simulator of ``diagram`` paced to the wall clock (rate 1 = real time)."""
    from pydrake.systems.analysis import Simulator
    simulator = Simulator(diagram)
    simulator.set_target_realtime_rate(realtime_rate)
    return simulator
