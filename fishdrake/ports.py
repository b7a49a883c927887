"""Port names of the tail station: the contract between simulation and hardware.

The simulated tail station (``fishdrake.station.MakeTailStation``) and the hardware
interface (``fishdrake.hardware.interface.HardwareTailInterface``) export the same
non-cheat ports, so a diagram built against one runs against the other. Names follow
the course packages' ``<model>.<signal>`` convention at a station boundary.

Inputs::

    tail.position           (N) desired joint angles θ_i [rad], relative (servo) angles.
    tail.flow_velocity      (2) velocity of the oncoming water relative to the rig,
                            expressed in the world frame [m/s]. Optional; unconnected it
                            is zero (still water, the tethered rig). The hardware accepts
                            it for port compatibility and ignores it: the rig's tank is still.

Outputs (non-cheat: exist on the rig too)::

    tail.position_commanded (N) the command the servos received [rad] (after clamping).
    tail.position_measured  (N) joint angles [rad].
    tail.velocity_measured  (N) joint angular velocities [rad/s].
    tail.current_measured   (N) motor currents [A].
    tail.thrust_measured    (1) forward (+x) force on the rig base [N], what the
                            load cell measures.

Simulation-only ("cheat") outputs are prefixed with ``sim.``; see the station docstring.
"""

POSITION = "tail.position"
FLOW_VELOCITY = "tail.flow_velocity"

POSITION_COMMANDED = "tail.position_commanded"
POSITION_MEASURED = "tail.position_measured"
VELOCITY_MEASURED = "tail.velocity_measured"
CURRENT_MEASURED = "tail.current_measured"
THRUST_MEASURED = "tail.thrust_measured"

STATION_INPUTS = (POSITION, FLOW_VELOCITY)
STATION_OUTPUTS = (
    POSITION_COMMANDED,
    POSITION_MEASURED,
    VELOCITY_MEASURED,
    CURRENT_MEASURED,
    THRUST_MEASURED,
)


def non_cheat_ports(system):
    """Returns ({input name: size}, {output name: size}) of ``system``'s station ports,
    leaving out the simulation-only ``sim.`` ports."""
    inputs = {}
    for i in range(system.num_input_ports()):
        port = system.get_input_port(i)
        if not port.get_name().startswith("sim."):
            inputs[port.get_name()] = port.size()
    outputs = {}
    for i in range(system.num_output_ports()):
        port = system.get_output_port(i)
        if not port.get_name().startswith("sim."):
            outputs[port.get_name()] = port.size()
    return inputs, outputs
