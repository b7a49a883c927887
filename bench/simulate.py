"""The simulation core side by side, in one process: bare plant + servo PD, the full swim
diagram, the periodic path, a fine-step reference and, when ``mujoco`` is importable (it
is not a dependency), the same chain in MuJoCo with its ellipsoid fluid model.

    python bench/simulate.py [--duration 20] [--repeats 3] [--links 2:6]

* bare: the trevally's MultibodyPlant tail with the servos' P and D as its implicit PD
  actuators, fed by the same C++ drive source and desired-state path as the station,
  nothing else (no water, no load cell, no loggers).
* empty Python force: bare plus one Python LeafSystem that reads the state and applies
  zero torques — what any load written in Python costs at the least.
* full: ``MakeSwimDiagram`` of the shipped trevally scenario (tethered), simulated for
  the whole duration; ``run(path="full")`` end to end (logs, swim dynamics, summary)
  beside it.
* periodic: ``run(path="periodic")`` end to end: the tail until periodic, the rest repeated.
* accuracy: the default step's mean thrust and steady speed against the step → 0 limit
  extrapolated from h/2 and h/4 (f(h/4) + (f(h/4) − f(h/2))/3: the servo scheme is second
  order, tests/test_convergence.py prints the order), at the trevally's calibrated virtual
  mass (species.yaml).
* free: ``run()`` of the shipped ``trevally_free`` scenario (the tail on a forebody with a
  free base joint in the plant, the water's loads on both from one evaluation per step)
  end to end; mujoco free: the same chain behind a body that slides in x and y and turns
  about z, MuJoCo's ellipsoid fluid model on body and links, ``implicitfast`` at 1 ms, end
  time checked.
* python loads: the full and the free diagrams with ``hydro.loads_kernel: python``, the
  readable reference composition of the loads, beside the compiled default
  (``fishdrake.loads_kernel``, issue 18's deliverable 4): what compiling them saved.
* mujoco: the three links as capsule-like boxes with MuJoCo's ellipsoid fluid model, the
  same joint stiffness and damping as position actuators, ``implicitfast`` at 1 ms; a run
  counts only if MuJoCo's time reached the end (its Euler integrator diverges on this
  chain and MuJoCo then silently resets the state).

Each timing is the best of ``repeats``, the cases run round-robin (time.perf_counter) so they meet
the same load on a shared machine. The last line is one JSON
object: bare_rt, full_rt, periodic_rt, mujoco_rt, free_rt (``run`` of the shipped
trevally_free scenario end to end), mujoco_free_rt (real-time factors; null when not run),
full_over_bare_cost, full_python_loads_over_bare_cost, free_python_loads_rt, thrust_error_percent,
speed_error_percent.
"""

import argparse
import dataclasses
import json
import time

import numpy as np
from pydrake.multibody.parsing import Parser
from pydrake.multibody.plant import AddMultibodyPlant, MultibodyPlantConfig
from pydrake.systems.analysis import ApplySimulatorConfig, Simulator
from pydrake.systems.framework import DiagramBuilder, LeafSystem
from pydrake.systems.primitives import Adder, ConstantVectorSource, MatrixGain, TrajectorySource

from fishdrake.scenario import load_scenario
from fishdrake.simulate import run, simulator_config
from fishdrake.controllers import AddServoDesiredState
from fishdrake.simulate import commensurate_scenario
from fishdrake.station import (MakeSwimDiagram, command_lead_s, drive_trajectory, servo_pid_from, set_plant_pd_gains,
                               tail_design_from)
from fishdrake.tail_design import TAIL_LENGTH_M
from fishdrake.tail_model import make_tail_urdf

CALIBRATED_TREVALLY_KG_M = 0.2335  # python -m fishdrake.calibration, at the converged defaults (species.yaml)


class EmptyForce(LeafSystem):
    """The cheapest force a Python system can apply: it reads the plant state and returns
    zero joint torques. Its cost over the bare plant is the floor of any Python load."""

    def __init__(self, n):
        super().__init__()
        state = self.DeclareVectorInputPort("state", 2 * n)
        self.DeclareVectorOutputPort("generalized_force", n, lambda c, o: (state.Eval(c), o.SetZero()))


def bare_diagram(scenario, empty_python_force=False):
    dt = scenario.driver.time_step_s
    builder = DiagramBuilder()
    plant, _ = AddMultibodyPlant(MultibodyPlantConfig(time_step=dt, discrete_contact_approximation="sap"), builder)
    (model,) = Parser(plant).AddModelsFromString(make_tail_urdf(tail_design_from(scenario)), "urdf")
    plant.WeldFrames(plant.world_frame(), plant.GetFrameByName("tail_base"))
    plant.mutable_gravity_field().set_gravity_vector([0, 0, 0])
    explicit = set_plant_pd_gains(plant, servo_pid_from(scenario), scenario.driver.servo_scheme)
    plant.Finalize()
    n = plant.num_positions()
    source = builder.AddSystem(TrajectorySource(drive_trajectory(scenario, command_lead_s(scenario))))
    _, desired = AddServoDesiredState(builder, source.get_output_port(), plant.get_state_output_port(), n, dt,
                                      scenario.driver.servo_scheme, scenario.driver.goal_rate)
    builder.Connect(desired, plant.get_desired_state_input_port(model))
    zero = builder.AddSystem(ConstantVectorSource(np.zeros(n)))
    builder.Connect(zero.get_output_port(), plant.get_actuation_input_port())
    back_emf = builder.AddSystem(MatrixGain(np.hstack([np.zeros((n, n)), -np.diag(explicit)])))
    builder.Connect(plant.get_state_output_port(), back_emf.get_input_port())
    loads = builder.AddSystem(Adder(2, n))
    builder.Connect(back_emf.get_output_port(), loads.get_input_port(0))
    builder.Connect(loads.get_output_port(), plant.get_applied_generalized_force_input_port())
    if empty_python_force:
        force = builder.AddSystem(EmptyForce(n))
        builder.Connect(plant.get_state_output_port(), force.get_input_port())
        builder.Connect(force.get_output_port(), loads.get_input_port(1))
    else:
        idle = builder.AddSystem(ConstantVectorSource(np.zeros(n)))
        builder.Connect(idle.get_output_port(), loads.get_input_port(1))
    return builder.Build()


def advance_wall(diagram, scenario, duration):
    """Wall time [s] of one ``AdvanceTo(duration)`` of ``diagram`` from its initial state."""
    simulator = Simulator(diagram)
    ApplySimulatorConfig(simulator_config(scenario), simulator)
    simulator.Initialize()
    start = time.perf_counter()
    simulator.AdvanceTo(duration)
    return time.perf_counter() - start


def run_wall(scenario, path, results):
    start = time.perf_counter()
    results[path] = run(scenario, path=path).summary
    return time.perf_counter() - start


def best_interleaved(timers, repeats):
    """{name: best wall time} of each timer, run round-robin ``repeats`` times so that
    every case meets the same load on a shared machine (a ratio of two bests taken minutes
    apart says more about the neighbours than about the code)."""
    best = {name: np.inf for name in timers}
    for _ in range(repeats):
        for name, timer in timers.items():
            wall = timer()
            if wall is not None:
                best[name] = min(best[name], wall)
    return {name: (None if not np.isfinite(wall) else wall) for name, wall in best.items()}


def links_scenario(num_links, duration):
    lengths = [TAIL_LENGTH_M / num_links] * num_links
    p = [800] * (num_links - 1) + [3000]
    d = [0] * (num_links - 1) + [250]
    return load_scenario(scenario_name="trevally", scenario_text=json.dumps({
        "duration_s": duration, "trajectory": "wave", "tail": {"link_lengths_m": lengths, "fin_chord_m": 0.04},
        "servo": {"p_gains": p, "i_gains": [0] * num_links, "d_gains": d}}))


MJCF = """<mujoco model="fish_tail">
  <option timestep="0.001" integrator="implicitfast" density="997" viscosity="0.00089"/>
  <worldbody>{bodies}</worldbody>
  <actuator>{actuators}</actuator>
</mujoco>"""


def _mjcf_tail(design, direction=1.0):
    """The tail chain as nested MJCF bodies: links of ``design`` along +x (``direction``
    1) or hanging backwards along −x (−1, behind a free body), with the joint damping of
    the motor line, the links' masses and inertias, and ellipsoid fluid geoms."""
    body, close = "", ""
    for i, length in enumerate(design.link_lengths_m):
        mass, com, inertia = design.link_inertial(i)
        height = design.fin_width_m if i == design.num_links - 1 else design.link_height_m
        body += (f'<body name="link_{i + 1}" pos="{0 if i == 0 else direction * design.link_lengths_m[i - 1]} 0 0">'
                 f'<joint name="j{i}" type="hinge" axis="0 0 1" damping="{design.joint_damping_nm_s}" '
                 f'range="-1.57 1.57"/>'
                 f'<inertial pos="{direction * com[0]} 0 0" mass="{mass}" '
                 f'diaginertia="{inertia[0, 0]} {inertia[1, 1]} {inertia[2, 2]}"/>'
                 f'<geom type="box" size="{length / 2} {design.link_width_m / 2} {height / 2}" '
                 f'pos="{direction * length / 2} 0 0" fluidshape="ellipsoid" contype="0" conaffinity="0" mass="0"/>')
        close += "</body>"
    return body + close


def _timed_mujoco_run(mujoco, bodies, scenario, duration, label):
    """(wall time [s], final MjData) of ``duration`` s of MJCF ``bodies`` driven by the
    scenario's servos as position actuators, or None if MuJoCo did not reach the end with a
    finite state (its divergence resets the state silently)."""
    actuators = "".join(f'<position joint="j{i}" kp="{kp}" kv="{kd}"/>'
                        for i, (kp, kd) in enumerate(servo_pid_from(scenario).plant_pd_gains()))
    model = mujoco.MjModel.from_xml_string(MJCF.format(bodies=bodies, actuators=actuators))
    data = mujoco.MjData(model)
    drive = drive_trajectory(scenario)
    steps = int(round(duration / model.opt.timestep))
    start = time.perf_counter()
    for _ in range(steps):
        data.ctrl[:] = drive.value(data.time).ravel()
        mujoco.mj_step(model, data)
    wall = time.perf_counter() - start
    if not data.time >= duration - 1e-6 or not np.all(np.isfinite(data.qpos)):
        print(f"{label}: did not reach the end (time {data.time:.3f} s of {duration:g} s): not timed")
        return None
    return wall, data


def mujoco_wall(scenario, duration):
    """Wall time [s] of the tail chain in MuJoCo's ellipsoid fluid model at 1 ms, or None."""
    try:
        import mujoco
    except ImportError:
        return None
    timed = _timed_mujoco_run(mujoco, _mjcf_tail(tail_design_from(scenario)), scenario, duration, "mujoco")
    return None if timed is None else timed[0]


MJCF_FREE_BODY = """<body name="fish" pos="0 0 0">
      <joint name="surge" type="slide" axis="1 0 0"/>
      <joint name="sway" type="slide" axis="0 1 0"/>
      <joint name="yaw" type="hinge" axis="0 0 1"/>
      <inertial pos="{com} 0 0" mass="{mass}" diaginertia="{inertia} {inertia} {inertia}"/>
      <geom type="ellipsoid" size="{a} {b} {b}" pos="{com} 0 0" fluidshape="ellipsoid" contype="0" conaffinity="0"
            mass="0"/>
      {tail}
    </body>"""


def mujoco_free_wall(scenario, duration):
    """Wall time [s] of the same chain on a free base in MuJoCo's ellipsoid fluid model at
    1 ms (``implicitfast``), or None: the body (the scenario's m_b and J_bz, an ellipsoid of
    the body ahead of the tail with eq. (28)'s frontal area) slides in x, y and turns about
    z, the tail hangs behind it as in ``mujoco_wall``. Counted only if MuJoCo's time
    reached the end with a finite state."""
    try:
        import mujoco
    except ImportError:
        return None
    swim = scenario.swim
    radius = float(np.sqrt(swim.reference_area_m2 / np.pi))
    # The tail points backwards (−x) from the body's rear; MuJoCo's x is forward.
    free = MJCF_FREE_BODY.format(com=swim.center_of_mass_ahead_m, mass=swim.body_mass_kg, inertia=swim.J_bz_kg_m2,
                                 a=swim.lateral_length_m / 2, b=radius,
                                 tail=_mjcf_tail(tail_design_from(scenario), direction=-1.0))
    timed = _timed_mujoco_run(mujoco, free, scenario, duration, "mujoco free")
    if timed is None:
        return None
    wall, data = timed
    mujoco_free_wall.speed = -float(data.qvel[0])  # for the printout: its swim speed at the end
    return wall


def free_run_wall(scenario, results):
    start = time.perf_counter()
    results["free"] = run(scenario).summary
    return time.perf_counter() - start


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--duration", type=float, default=20.0)
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--links", default="2:6", help="link counts for the cost-against-N table, A:B")
    args = parser.parse_args()
    text = f"{{duration_s: {args.duration}, hydro: {{virtual_mass_kg_m: {CALIBRATED_TREVALLY_KG_M}}}}}"
    scenario = commensurate_scenario(load_scenario(scenario_name="trevally", scenario_text=text))
    dt = scenario.driver.time_step_s  # the shipped step as run: 5 ms shortened to ≥ 400 steps per period
    diagrams = {"bare": bare_diagram(scenario), "empty": bare_diagram(scenario, empty_python_force=True),
                "full": MakeSwimDiagram(scenario).diagram}
    results = {}
    timers = {name: (lambda d=d: advance_wall(d, scenario, args.duration)) for name, d in diagrams.items()}
    timers["run_full"] = lambda: run_wall(scenario, "full", results)
    timers["run_periodic"] = lambda: run_wall(scenario, "periodic", results)
    timers["mujoco"] = lambda: mujoco_wall(scenario, args.duration)
    free_scenario = load_scenario(scenario_name="trevally_free", scenario_text=f"{{duration_s: {args.duration}}}")
    timers["free"] = lambda: free_run_wall(free_scenario, results)
    timers["mujoco_free"] = lambda: mujoco_free_wall(free_scenario, args.duration)
    python_scenario, python_free = (dataclasses.replace(s, hydro=dataclasses.replace(s.hydro, loads_kernel="python"))
                                    for s in (scenario, free_scenario))
    timers["full_python"] = lambda: advance_wall(MakeSwimDiagram(python_scenario).diagram, scenario, args.duration)
    timers["free_python"] = lambda: free_run_wall(python_free, {})
    wall = best_interleaved(timers, args.repeats)
    bare_wall, empty_wall, full_wall = wall["bare"], wall["empty"], wall["full"]
    bare_rt, full_rt = args.duration / bare_wall, args.duration / full_wall
    full_run_rt, periodic_rt = args.duration / wall["run_full"], args.duration / wall["run_periodic"]
    mujoco_rt = None if wall["mujoco"] is None else args.duration / wall["mujoco"]
    full, periodic = results["full"], results["periodic"]
    steps = args.duration / dt
    print(f"trevally at m = {CALIBRATED_TREVALLY_KG_M} kg/m, {args.duration:g} s simulated, step {dt * 1e3:g} ms, "
          f"log period {scenario.log_period_s * 1e3:g} ms; best of {args.repeats}, interleaved")
    print(f"bare plant + servo PD      : {bare_rt:7.1f}× real time ({bare_wall / steps * 1e6:5.0f} µs per step)")
    print(f"bare + empty Python force  : {args.duration / empty_wall:7.1f}× real time ({empty_wall / steps * 1e6:5.0f} µs "
          f"per step); cost / bare {empty_wall / bare_wall:.2f}: the floor of any load computed in Python")
    print(f"full swim diagram          : {full_rt:7.1f}× real time ({full_wall / steps * 1e6:5.0f} µs per step); "
          f"cost full / bare {full_wall / bare_wall:.2f}")
    print(f"run(path='full') end to end: {full_run_rt:7.1f}× real time ({wall['run_full']:.3f} s)")
    print(f"run(path='periodic')       : {periodic_rt:7.1f}× real time ({wall['run_periodic']:.3f} s; tail simulated "
          f"{periodic.tail_simulated_s:.2f} s); mean thrust {periodic.mean_thrust_n * 1e3:.3f} mN vs full "
          f"{full.mean_thrust_n * 1e3:.3f} mN")
    print("mujoco ellipsoid fluid 1 ms: " + ("not run (mujoco not importable or not at the end)" if mujoco_rt is None
                                          else f"{mujoco_rt:7.1f}× real time ({wall['mujoco']:.3f} s)"))
    free_rt = args.duration / wall["free"]
    mujoco_free_rt = None if wall["mujoco_free"] is None else args.duration / wall["mujoco_free"]
    free = results["free"]
    print(f"free trevally, run() end to end: {free_rt:7.1f}× real time ({wall['free']:.3f} s); mean speed "
          f"{free.steady_speed_m_s * 100:.2f} cm/s at m = {free.virtual_mass_kg_m:.4g} kg/m")
    print("mujoco free base, 1 ms     : " + ("not run (mujoco not importable or not at the end)"
                                          if mujoco_free_rt is None else
                                          f"{mujoco_free_rt:7.1f}× real time ({wall['mujoco_free']:.3f} s; its "
                                          f"speed at the end {mujoco_free_wall.speed * 100:.1f} cm/s)"))
    full_python, free_python = wall["full_python"], wall["free_python"]
    print(f"python loads (reference)   : full diagram {args.duration / full_python:7.1f}× real time, cost / bare "
          f"{full_python / bare_wall:.2f}; free run {args.duration / free_python:7.1f}× ({free_python:.3f} s); "
          "the rows above run the compiled loads")

    fine = {}
    for factor in (2, 4):
        fine_scenario = load_scenario(scenario_name="trevally", scenario_text=text[:-1] +
                                      f", driver: !SimulatedTail {{time_step_s: {dt / factor}, min_steps_per_period: 0}}}}")
        fine[factor] = run(fine_scenario).summary
    errors = {}
    for name in ("mean_thrust_n", "max_thrust_n", "min_thrust_n", "mean_lighthill_thrust_n", "steady_speed_m_s"):
        limit = getattr(fine[4], name) + (getattr(fine[4], name) - getattr(fine[2], name)) / 3  # second order
        errors[name] = 100 * (getattr(periodic, name) / limit - 1)
        print(f"{name:24s}: {getattr(periodic, name):.6g} at {dt * 1e3:g} ms, limit {limit:.6g} "
              f"({errors[name]:+.2f} %)")
    lag_limit = fine[4].phase_lag_deg + (fine[4].phase_lag_deg - fine[2].phase_lag_deg) / 3
    print(f"phase lags (deg)          : {np.round(periodic.phase_lag_deg, 3)} vs limit {np.round(lag_limit, 3)}")

    first, last = (int(v) for v in args.links.split(":"))
    print("links  bare ×RT  full ×RT  cost full/bare")
    for num_links in range(first, last + 1):
        s = links_scenario(num_links, min(args.duration, 10.0))
        walls = best_interleaved({"bare": lambda d=bare_diagram(s): advance_wall(d, s, s.duration_s),
                                  "full": lambda d=MakeSwimDiagram(s).diagram: advance_wall(d, s, s.duration_s)},
                                 args.repeats)
        bw, fw = walls["bare"], walls["full"]
        print(f"{num_links:5d}  {s.duration_s / bw:8.1f}  {s.duration_s / fw:8.1f}  {fw / bw:14.2f}")
    print(json.dumps({"bare_rt": round(bare_rt, 2), "full_rt": round(full_rt, 2), "periodic_rt": round(periodic_rt, 2),
                      "mujoco_rt": None if mujoco_rt is None else round(mujoco_rt, 2),
                      "free_rt": round(free_rt, 2),
                      "mujoco_free_rt": None if mujoco_free_rt is None else round(mujoco_free_rt, 2),
                      "full_over_bare_cost": round(full_wall / bare_wall, 3),
                      "full_python_loads_over_bare_cost": round(full_python / bare_wall, 3),
                      "free_python_loads_rt": round(args.duration / free_python, 2),
                      "thrust_error_percent": round(errors["mean_thrust_n"], 3),
                      "speed_error_percent": round(errors["steady_speed_m_s"], 3)}))


if __name__ == "__main__":
    main()
