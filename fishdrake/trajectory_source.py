"""The wave-trajectory source: a species' desired joint motion as a Drake system. The motion
itself (the drive, the wave's joint table, the ramp, a scenario's ``desired_trajectory``) is
``fishdrake.drives``, plain numpy below the systems; its names are imported here for the
callers that read them from this module."""

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.systems.framework import LeafSystem, ValueProducer

from fishdrake.drives import (TRAJECTORY_KINDS, PeriodicJointTable, desired_trajectory,  # noqa: F401
                              ramped_state, smooth_ramp, wave_joint_table)


class WaveTrajectorySource(LeafSystem):
    """Desired joint motion of a species.

    .. pydrake_system::

        name: WaveTrajectorySource
        output_ports:
        - desired_state
        - position

    ``trajectory`` is a ``HarmonicDrive`` (eq. 3: Table 5.1's amplitudes, phases and
    frequency) or a ``PeriodicJointTable`` (the body wave discretized onto the links,
    eq. 7–13). ``desired_state`` is (θ, θ̇) [rad, rad/s] of the N joints; ``position``
    θ alone (the command the servos receive). ``ramp_s`` > 0 fades the motion in with
    a smooth-step over the first ramp_s seconds, so the servos do not start with a jump.
    """

    def __init__(self, trajectory, ramp_s=0.0):
        super().__init__()
        if ramp_s < 0 or not np.isfinite(ramp_s):
            raise ValueError(f"ramp_s must be finite and ≥ 0 s, got {ramp_s!r}")
        self.trajectory = trajectory
        self.ramp_s = float(ramp_s)
        n = trajectory.num_joints
        self._n = n
        self._cache = self.DeclareCacheEntry(
            "state", ValueProducer(allocate=lambda: AbstractValue.Make(np.zeros(2 * n)),
                                   calc=lambda c, v: v.set_value(self.state_at(c.get_time()))),
            prerequisites_of_calc={self.time_ticket()})
        deps = {self._cache.ticket()}
        self.DeclareVectorOutputPort("desired_state", 2 * n, self._calc_state, prerequisites_of_calc=deps)
        self.DeclareVectorOutputPort("position", n, self._calc_position, prerequisites_of_calc=deps)

    def state_at(self, t):
        """The desired state [θ, θ̇] at time ``t`` [s], ramped in over ``ramp_s``."""
        return ramped_state(self.trajectory, self.ramp_s, t)

    def _calc_state(self, context, output):
        output.SetFromVector(self._cache.Eval(context))

    def _calc_position(self, context, output):
        output.SetFromVector(self._cache.Eval(context)[: self._n])
