"""Real-time factor of the full trevally swim diagram against the bare plant and servo.

    python bench/simulate.py [--duration 20] [--repeats 3]

"Full": MakeSwimDiagram of the shipped trevally scenario (source, servo, plant, drag,
Lighthill thrust, load cell, swim dynamics, loggers). "Bare": the same wave source,
command interpolation, ServoPid and MultibodyPlant tail with the same time step and
servo mode, and nothing else. Each figure is the best of ``repeats`` runs of
``Simulator.AdvanceTo(duration)`` timed with time.perf_counter (build excluded).
"""

import argparse
import time

import numpy as np
from pydrake.multibody.parsing import Parser
from pydrake.multibody.plant import AddMultibodyPlant, MultibodyPlantConfig
from pydrake.systems.analysis import ApplySimulatorConfig, Simulator
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import StateInterpolatorWithDiscreteDerivative

from fishdrake.scenario import load_scenario
from fishdrake.simulate import simulator_config
from fishdrake.station import (MakeSwimDiagram, desired_trajectory, servo_pid_from, set_plant_pd_gains,
                               tail_design_from)
from fishdrake.tail_model import make_tail_urdf
from fishdrake.trajectory_source import WaveTrajectorySource


def bare_diagram(scenario):
    dt = scenario.driver.time_step_s
    builder = DiagramBuilder()
    plant, _ = AddMultibodyPlant(MultibodyPlantConfig(time_step=dt, discrete_contact_approximation="sap"), builder)
    (model,) = Parser(plant).AddModelsFromString(make_tail_urdf(tail_design_from(scenario)), "urdf")
    plant.WeldFrames(plant.world_frame(), plant.GetFrameByName("tail_base"))
    plant.mutable_gravity_field().set_gravity_vector([0, 0, 0])
    pid = servo_pid_from(scenario)
    set_plant_pd_gains(plant, pid)
    plant.Finalize()
    n = plant.num_positions()
    source = builder.AddSystem(WaveTrajectorySource(desired_trajectory(scenario), scenario.ramp_s))
    interpolator = builder.AddSystem(StateInterpolatorWithDiscreteDerivative(n, dt, True))
    builder.AddSystem(pid)
    builder.Connect(source.GetOutputPort("position"), interpolator.get_input_port())
    builder.Connect(interpolator.get_output_port(), pid.GetInputPort("desired_state"))
    builder.Connect(plant.get_state_output_port(), pid.GetInputPort("estimated_state"))
    builder.Connect(pid.GetOutputPort("control"), plant.get_actuation_input_port())
    if pid.pd_in_plant:
        builder.Connect(interpolator.get_output_port(), plant.get_desired_state_input_port(model))
    return builder.Build()


def realtime_factor(diagram, scenario, duration, repeats):
    best = np.inf
    for _ in range(repeats):
        simulator = Simulator(diagram)
        ApplySimulatorConfig(simulator_config(scenario), simulator)
        simulator.Initialize()
        start = time.perf_counter()
        simulator.AdvanceTo(duration)
        best = min(best, time.perf_counter() - start)
    return duration / best, best


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--duration", type=float, default=20.0)
    parser.add_argument("--repeats", type=int, default=3)
    args = parser.parse_args()
    scenario = load_scenario(scenario_name="trevally", scenario_text=f"{{duration_s: {args.duration}}}")
    full = MakeSwimDiagram(scenario).diagram
    bare = bare_diagram(scenario)
    rtf_full, wall_full = realtime_factor(full, scenario, args.duration, args.repeats)
    rtf_bare, wall_bare = realtime_factor(bare, scenario, args.duration, args.repeats)
    dt = scenario.driver.time_step_s
    mode = "implicit PD in the plant" if scenario.servo.pd_in_plant else "explicit ServoPid"
    print(f"trevally, {args.duration:g} s simulated, time step {dt * 1e3:g} ms, servo: {mode}, "
          f"log period {scenario.log_period_s * 1e3:g} ms; best of {args.repeats}")
    print(f"full swim diagram : {rtf_full:7.1f}× real time ({wall_full:.2f} s wall, "
          f"{wall_full / (args.duration / dt) * 1e6:.0f} µs per step)")
    print(f"plant + servo PID : {rtf_bare:7.1f}× real time ({wall_bare:.2f} s wall, "
          f"{wall_bare / (args.duration / dt) * 1e6:.0f} µs per step)")
    print(f"cost ratio full / bare: {wall_full / wall_bare:.2f}")


if __name__ == "__main__":
    main()
