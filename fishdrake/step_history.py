"""The diagram's step histories in one C++ system.

The servo law reads the goals of the last two steps (g_k−1, g_k−2, for its BDF2 goal rate)
and the water's loads read the plant's state one step back (to extrapolate the discrete
plant's velocity to its position's instant). Each of those was once a ``ZeroOrderHold`` of
its own. A hold whose output reaches the plant costs about 2 µs per step on this 2-core
machine: its own discrete update, and the cache invalidation that update sends through
the loads (or the servo's feed-forward) into the plant's inputs (the free trevally's step
with 0, 1 and 4 extra holds feeding its loads: 62.3, 66.2 and 72.4 µs, December 2026).
``AddStepHistory`` holds every signal's past samples in the state of one discrete
``LinearSystem`` at the plant's period instead: one update and one invalidation per step.

Its output y is every signal now and in the past, signal after signal, newest first:
[s_1(t_k), s_1(t_k−1), …, s_1(t_k−L₁), s_2(t_k), …] (``StepHistory.columns``). The "now"
part passes straight through (y's D matrix), so a reader of y needs no other port. Its
state update is a shift: at t_k the newest past sample takes the input's value and every
older one its newer neighbour's, exactly as a chain of holds does (the matrices are 0 and
1, so every value is copied exactly; ``tests/test_step_history.py``).

Sampling order: a hold's value at t_k is its sample of t_k−1, because every discrete update
at t_k reads the state before any of them is applied. A plant with sampled output ports
takes its step first, so its state output at t_k is already x[k+1]; its state one step
back is then two samples back (``plant_state_lag``).
"""

from dataclasses import dataclass

import numpy as np
from pydrake.systems.primitives import LinearSystem, Multiplexer


def plant_state_lag(plant):
    """How many of the history's samples back the discrete ``plant``'s state one step
    earlier sits [samples]: 1 with live output ports, 2 with sampled ones (see above)."""
    return 2 if plant.has_sampled_output_ports() else 1


@dataclass
class StepHistory:
    """The system ``AddStepHistory`` built and where each signal sits in its output.

    ``sizes`` and ``lags``: each signal's size and how many past samples it keeps, in the
    output's order (dicts keep their insertion order)."""

    system: object
    sizes: dict
    lags: dict

    def output_port(self):
        """y: every signal now and in the past (module docstring)."""
        return self.system.get_output_port()

    def size(self):
        """The size of y."""
        return sum(n * (1 + self.lags[name]) for name, n in self.sizes.items())

    def columns(self, name, back=0):
        """The slice of y holding signal ``name`` ``back`` samples ago (0: now)."""
        if name not in self.sizes:
            raise KeyError(f"the step history holds no signal {name!r}; it holds {', '.join(self.sizes)}")
        if not 0 <= back <= self.lags[name]:
            raise ValueError(f"signal {name!r} keeps {self.lags[name]} past samples, not {back}")
        start = 0
        for other, n in self.sizes.items():
            if other == name:
                return slice(start + back * n, start + (back + 1) * n)
            start += n * (1 + self.lags[other])

    def selection(self, parts):
        """The 0/1 matrix (Σ sizes of ``parts`` × size of y) that picks ``parts``, a list of
        (name, back), out of y, stacked in that order: a ``MatrixGain`` of K @ selection
        applies K to the stacked parts."""
        rows = []
        width = self.size()
        for name, back in parts:
            block = np.zeros((self.sizes[name], width))
            block[:, self.columns(name, back)] = np.eye(self.sizes[name])
            rows.append(block)
        return np.vstack(rows)

    def start(self, root_context, name, value):
        """Sets every past sample of signal ``name`` to ``value`` in ``root_context`` (a
        signal that was constant before the start, as a body moving at U₀ was)."""
        value = np.asarray(value, dtype=float)
        if value.shape != (self.sizes[name],):
            raise ValueError(f"signal {name!r} has {self.sizes[name]} entries, got a value of shape {value.shape}")
        context = self.system.GetMyMutableContextFromRoot(root_context)
        state = context.get_discrete_state_vector().CopyToVector()
        start = 0
        for other, n in self.sizes.items():
            if other == name:
                state[start:start + n * self.lags[name]] = np.tile(value, self.lags[name])
            start += n * self.lags[other]
        context.SetDiscreteState(state)


def AddStepHistory(builder, time_step_s, signals, name="step_history"):
    """Adds one discrete ``LinearSystem`` at period ``time_step_s`` [s] (with a C++
    ``Multiplexer`` of its inputs) that holds the past samples of ``signals``, a list of
    (name, output port, lags ≥ 0: past samples kept); returns its ``StepHistory``. Every
    past sample starts at zero (``StepHistory.start`` sets another start)."""
    if not np.isfinite(time_step_s) or time_step_s <= 0:
        raise ValueError(f"time_step_s = {time_step_s!r} must be finite and > 0 s")
    sizes, lags = {}, {}
    for signal, port, lag in signals:
        if signal in sizes:
            raise ValueError(f"signal {signal!r} is given twice")
        if int(lag) != lag or lag < 0:
            raise ValueError(f"signal {signal!r}: lags = {lag!r} must be a whole number ≥ 0")
        sizes[signal], lags[signal] = port.size(), int(lag)
    history = StepHistory(None, sizes, lags)
    nu, nz, ny = sum(sizes.values()), sum(n * lags[s] for s, n in sizes.items()), history.size()
    A, B, C, D = np.zeros((nz, nz)), np.zeros((nz, nu)), np.zeros((ny, nz)), np.zeros((ny, nu))
    u = z = 0
    for signal, n in sizes.items():
        now = history.columns(signal).start
        D[now:now + n, u:u + n] = np.eye(n)
        for back in range(1, lags[signal] + 1):
            row = z + (back - 1) * n  # this past sample's place in the state
            B_or_A = (B, u) if back == 1 else (A, row - n)  # the newest takes the input, older ones their neighbour
            B_or_A[0][row:row + n, B_or_A[1]:B_or_A[1] + n] = np.eye(n)
            C[now + back * n:now + (back + 1) * n, row:row + n] = np.eye(n)
        u += n
        z += n * lags[signal]
    mux = builder.AddNamedSystem(f"{name}_inputs", Multiplexer(list(sizes.values())))
    for i, (_, port, _) in enumerate(signals):
        builder.Connect(port, mux.get_input_port(i))
    history.system = builder.AddNamedSystem(name, LinearSystem(A, B, C, D, time_step_s))
    builder.Connect(mux.get_output_port(), history.system.get_input_port())
    return history
