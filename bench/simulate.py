"""The simulation core side by side, in one process: bare plant + servo PD, the full swim
diagram, the periodic path, a fine-step reference and, when ``mujoco`` is importable (it
is not a dependency), the same chain in MuJoCo with its ellipsoid fluid model.

    python bench/simulate.py [--duration 20] [--repeats 3] [--links 2:6]

* bare: the trevally's MultibodyPlant tail with the servos' P and D as the station runs
  them (``driver.servo_pd``: implicit joint damping plus the C++ feed-forward by default;
  SAP's PD actuators beside it), fed by the same C++ drive source and desired-state path
  as the station, nothing else (no water, no load cell, no loggers); its output ports
  live as the lean station's (``station.plant_ports_sampled``).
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
* equal accuracy (issue 26): MuJoCo's step → 0 limit is found in the same run (steps
  halving from 2 ms on the tethered joint amplitudes of a 6 s run, from 4 ms on the free
  chain's mean speed over the last period of the run; the limit extrapolated from the three
  finest with the order they show), and MuJoCo is timed at its largest step within 1 % of
  it beside the 1 ms line; its free chain is also run at that step from rest until its
  period-mean speed is within ``steady_state.SPEED_TOLERANCE`` of its fixed point (the
  same estimate the steady path stops on), against fishdrake's free steady path
  (``steady_state.settle_free_speed``) to its settled speed.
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
speed_error_percent, and (issue 26) mujoco_converged_step_s, mujoco_converged_rt, mujoco_free_converged_step_s,
mujoco_free_settle_wall_s, free_steady_wall_s, bare_us_per_step, full_us_per_step, periodic_wall_s,
free_wall_s (null where MuJoCo is absent or did not converge), steady_run_wall_s (``run(path="steady")`` of
trevally_free end to end: the search, the orbit's period, the summary), free_speed_error_percent and
free_coarse_error_percent (the free settled speed at the shipped step and at the coarsest step the scenario
checks allow, ``FREE_COARSE_STEP_S``, against its own step → 0 limit), free_coarse_step_s and free_coarse_wall_s (the
free run from rest at that step: fishdrake timed at a step of MuJoCo's accuracy or better, as MuJoCo is). The bare plant runs the scenario's
``driver.servo_pd`` (the damping formulation by default); SAP's PD actuators are timed beside it.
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
from fishdrake.station import (MakeSwimDiagram, command_lead_s, desired_trajectory, drive_trajectory, plant_ports_sampled,
                               servo_pid_from, servo_feedforward_gains, set_plant_pd_gains, tail_design_from)
from fishdrake.kinematics import fit_first_harmonic
from fishdrake.steady_state import SPEED_TOLERANCE, settle_free_speed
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


def bare_diagram(scenario, empty_python_force=False, servo_pd=None):
    """The plant and the servos' PD law alone, in the scenario's ``driver.servo_pd``
    formulation (or ``servo_pd``): "damping" (joint damping + the C++ feed-forward) or
    "sap" (SAP's PD actuators)."""
    dt = scenario.driver.time_step_s
    formulation = scenario.driver.servo_pd if servo_pd is None else servo_pd
    builder = DiagramBuilder()
    # Its ports as the lean station's: live where no ServoPid is in the loop (station.plant_ports_sampled).
    plant, _ = AddMultibodyPlant(MultibodyPlantConfig(time_step=dt, discrete_contact_approximation="sap",
                                                      use_sampled_output_ports=plant_ports_sampled(True, True)), builder)
    (model,) = Parser(plant).AddModelsFromString(make_tail_urdf(tail_design_from(scenario)), "urdf")
    plant.WeldFrames(plant.world_frame(), plant.GetFrameByName("tail_base"))
    plant.mutable_gravity_field().set_gravity_vector([0, 0, 0])
    controller = servo_pid_from(scenario)
    explicit = set_plant_pd_gains(plant, controller, scenario.driver.servo_scheme, formulation)
    plant.Finalize()
    n = plant.num_positions()
    source = builder.AddSystem(TrajectorySource(drive_trajectory(scenario, command_lead_s(scenario))))
    gains = servo_feedforward_gains(controller, scenario.driver.servo_scheme) if formulation == "damping" else None
    _, desired = AddServoDesiredState(builder, source.get_output_port(), plant.get_state_output_port(), n, dt,
                                      scenario.driver.servo_scheme, scenario.driver.goal_rate, feedforward_gains=gains)
    if formulation == "damping":
        builder.Connect(desired, plant.get_actuation_input_port())
    else:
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
  <option timestep="{timestep}" integrator="implicitfast" density="997" viscosity="0.00089"/>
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


def _timed_mujoco_run(mujoco, bodies, scenario, duration, label, timestep=1e-3, record=None, stop=None):
    """(wall time [s], final MjData, recorded samples) of ``duration`` s of MJCF ``bodies``
    driven by the scenario's servos as position actuators at ``timestep`` [s], or None if
    MuJoCo did not reach the end with a finite state (its divergence resets the state
    silently). ``record(data)`` is sampled every step into the third item (its cost is in
    the wall time: give it only to the accuracy runs); ``stop(data, samples)`` called at
    every drive period ends the run early when it returns True."""
    actuators = "".join(f'<position joint="j{i}" kp="{kp}" kv="{kd}"/>'
                        for i, (kp, kd) in enumerate(servo_pid_from(scenario).plant_pd_gains()))
    model = mujoco.MjModel.from_xml_string(MJCF.format(bodies=bodies, actuators=actuators, timestep=timestep))
    data = mujoco.MjData(model)
    drive = drive_trajectory(scenario, end_s=duration + desired_trajectory(scenario).period_s)
    steps = int(round(duration / model.opt.timestep))
    per_period = int(round(desired_trajectory(scenario).period_s / timestep))
    samples = []
    start = time.perf_counter()
    for k in range(steps):
        data.ctrl[:] = drive.value(data.time).ravel()
        mujoco.mj_step(model, data)
        if record is not None:
            samples.append(record(data))
        if stop is not None and (k + 1) % per_period == 0 and stop(data):
            break
    wall = time.perf_counter() - start
    ended = data.time >= duration - 1e-6 or stop is not None
    if not ended or not np.all(np.isfinite(data.qpos)):
        print(f"{label}: did not reach the end (time {data.time:.3f} s of {duration:g} s): not timed")
        return None
    return wall, data, samples


def mujoco_wall(scenario, duration, timestep=1e-3):
    """Wall time [s] of the tail chain in MuJoCo's ellipsoid fluid model at ``timestep``, or None."""
    try:
        import mujoco
    except ImportError:
        return None
    timed = _timed_mujoco_run(mujoco, _mjcf_tail(tail_design_from(scenario)), scenario, duration, "mujoco",
                              timestep=timestep)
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


def _mjcf_free(scenario):
    swim = scenario.swim
    radius = float(np.sqrt(swim.reference_area_m2 / np.pi))
    # The tail points backwards (−x) from the body's rear; MuJoCo's x is forward.
    return MJCF_FREE_BODY.format(com=swim.center_of_mass_ahead_m, mass=swim.body_mass_kg, inertia=swim.J_bz_kg_m2,
                                 a=swim.lateral_length_m / 2, b=radius,
                                 tail=_mjcf_tail(tail_design_from(scenario), direction=-1.0))


def mujoco_amplitudes(mujoco, scenario, timestep, duration):
    """MuJoCo's joint amplitudes [rad] (first-harmonic fits over the last two drive
    periods of ``duration`` s) at ``timestep``, or None if it did not reach the end."""
    timed = _timed_mujoco_run(mujoco, _mjcf_tail(tail_design_from(scenario)), scenario, duration,
                              f"mujoco {timestep * 1e3:g} ms", timestep, record=lambda d: (d.time, *d.qpos))
    if timed is None:
        return None
    samples = np.array(timed[2])
    period = desired_trajectory(scenario).period_s
    last = samples[:, 0] >= samples[-1, 0] - 2 * period
    return fit_first_harmonic(samples[last, 0], samples[last, 1:], 1.0 / period)[1]


def mujoco_free_speed(mujoco, scenario, timestep, duration):
    """MuJoCo's free chain's mean speed over the last drive period of ``duration`` s from
    rest [m/s] (its surge slide's travel over the period / T), or None."""
    period = desired_trajectory(scenario).period_s
    timed = _timed_mujoco_run(mujoco, _mjcf_free(scenario), scenario, duration, f"mujoco free {timestep * 1e3:g} ms",
                              timestep, record=lambda d: (d.time, d.qpos[0]))
    if timed is None:
        return None
    samples = np.array(timed[2])
    back = int(round(period / timestep))  # the chain swims toward MuJoCo's −x
    return float(-(samples[-1, 1] - samples[-1 - back, 1]) / (samples[-1, 0] - samples[-1 - back, 0]))


def converged_step(measure, steps, tolerance=0.01):
    """The largest of ``steps`` (coarse to fine, halving) whose figure ``measure(step)``
    (an array) is within ``tolerance`` of the step → 0 limit in every entry, the limit
    extrapolated from the two finest with the order the three finest show (at least 1).
    Returns (step or None, {step: relative error}, limit)."""
    values = {step: measure(step) for step in steps}
    if any(values[h] is None for h in steps[-3:]):
        return None, {}, None
    f1, f2, f3 = (np.asarray(values[h], dtype=float) for h in steps[-3:])
    order = max(float(np.log2(np.max(np.abs(f1 - f2)) / max(np.max(np.abs(f2 - f3)), 1e-15))), 1.0)
    limit = f3 + (f3 - f2) / (2 ** order - 1)
    errors = {h: (np.inf if values[h] is None else float(np.max(np.abs(np.asarray(values[h]) / limit - 1))))
              for h in steps}
    within = [h for h in steps if errors[h] <= tolerance]
    return (max(within) if within else None), errors, limit


def mujoco_free_settle_wall(mujoco, scenario, timestep, tolerance, max_s=600.0):
    """(wall time [s], settled speed [m/s], simulated time [s]) of MuJoCo's free chain
    from rest at ``timestep`` until its period-mean speed is within ``tolerance`` of its
    fixed point, by the same estimate the steady path stops on: the change over the last
    period over one minus the ratio of the last two changes. None if it does not settle
    within ``max_s`` or diverges."""
    period = desired_trajectory(scenario).period_s
    means = []
    last = {"x": 0.0}

    def stop(data):
        x = float(data.qpos[0])
        means.append(-(x - last["x"]) / period)  # the chain swims toward MuJoCo's −x
        last["x"] = x
        if data.time < scenario.ramp_s + 3 * period:
            return False
        d1, d2 = means[-1] - means[-2], means[-2] - means[-3]
        ratio = d1 / d2 if d2 != 0 else 0.0
        distance = abs(d1 / (1 - ratio)) if 0 <= ratio < 1 else np.inf
        return distance <= tolerance * abs(means[-1])

    timed = _timed_mujoco_run(mujoco, _mjcf_free(scenario), scenario, max_s, "mujoco free settle", timestep, stop=stop)
    if timed is None or len(means) * period >= max_s - 1e-6:
        return None
    return timed[0], means[-1], len(means) * period


def mujoco_free_wall(scenario, duration, timestep=1e-3):
    """Wall time [s] of the same chain on a free base in MuJoCo's ellipsoid fluid model at
    1 ms (``implicitfast``), or None: the body (the scenario's m_b and J_bz, an ellipsoid of
    the body ahead of the tail with eq. (28)'s frontal area) slides in x, y and turns about
    z, the tail hangs behind it as in ``mujoco_wall``. Counted only if MuJoCo's time
    reached the end with a finite state."""
    try:
        import mujoco
    except ImportError:
        return None
    timed = _timed_mujoco_run(mujoco, _mjcf_free(scenario), scenario, duration, "mujoco free",
                              timestep=timestep)
    if timed is None:
        return None
    wall, data, _ = timed
    mujoco_free_wall.speed = -float(data.qvel[0])  # for the printout: its swim speed at the end
    return wall


MUJOCO_STEPS = (2e-3, 1e-3, 5e-4, 2.5e-4, 1.25e-4, 6.25e-5)  # tethered, coarse to fine [s]
MUJOCO_FREE_STEPS = (4e-3, 2e-3, 1e-3, 5e-4, 2.5e-4)  # free [s]


def _import_mujoco():
    try:
        import mujoco
    except ImportError:
        print("mujoco not importable: its lines are skipped (pip install mujoco to compare)")
        return None
    return mujoco


def free_steady_wall(scenario, results):
    start = time.perf_counter()
    results["free_steady"] = settle_free_speed(scenario)
    return time.perf_counter() - start


#: The coarsest plant step the scenario checks allow (``scenario``: the implicit servo loop's
#: bound), at which the free run is timed beside the shipped step.
FREE_COARSE_STEP_S = 0.01


def free_step_errors(duration):
    """The free trevally's settled speed (``settle_free_speed``) at the shipped step and at
    ``FREE_COARSE_STEP_S``, each against the step → 0 limit extrapolated from the shipped
    step's 1/2, 1/4 and 1/8 with the order those three show: (errors [%] and steps [s],
    the coarse scenario for a timed run of ``duration`` s)."""
    def at(step):
        text = (f"{{duration_s: {duration}, driver: !SimulatedTail {{time_step_s: {step}, "
                "min_steps_per_period: 0}}")
        return commensurate_scenario(load_scenario(scenario_name="trevally_free", scenario_text=text))

    shipped = commensurate_scenario(load_scenario(scenario_name="trevally_free",
                                                  scenario_text=f"{{duration_s: {duration}}}"))
    h = shipped.driver.time_step_s
    coarse = at(FREE_COARSE_STEP_S)
    speeds = [settle_free_speed(s).speed_m_s for s in (shipped, coarse, at(h / 2), at(h / 4), at(h / 8))]
    f1, f2, f3 = speeds[2:]
    order = max(float(np.log2(abs(f1 - f2) / max(abs(f2 - f3), 1e-15))), 1.0)
    limit = f3 + (f3 - f2) / (2 ** order - 1)
    return ({"shipped": 100 * (speeds[0] / limit - 1), "coarse": 100 * (speeds[1] / limit - 1), "order": order,
             "shipped_step_s": h, "coarse_step_s": coarse.driver.time_step_s}, coarse)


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
    diagrams = {"bare": bare_diagram(scenario), "bare_sap": bare_diagram(scenario, servo_pd="sap"),
                "empty": bare_diagram(scenario, empty_python_force=True), "full": MakeSwimDiagram(scenario).diagram}
    results = {}
    free_scenario = load_scenario(scenario_name="trevally_free", scenario_text=f"{{duration_s: {args.duration}}}")
    # MuJoCo's own step → 0 limit, found before the timing: the tethered joint amplitudes
    # (a 6 s run, fits over its last two periods) and the free chain's mean speed over the
    # last period of the run; each engine is timed at its step for ≤ 1 % of its own limit.
    mujoco = _import_mujoco()
    step_m = step_f = settle = None
    if mujoco is not None:
        step_m, errors_m, _ = converged_step(lambda h: mujoco_amplitudes(mujoco, scenario, h, 6.0), MUJOCO_STEPS)
        print("mujoco tethered amplitudes, error against its own limit: " +
              ", ".join(f"{h * 1e3:g} ms {100 * e:.2f} %" for h, e in errors_m.items()))
        step_f, errors_f, _ = converged_step(lambda h: mujoco_free_speed(mujoco, free_scenario, h, args.duration),
                                             MUJOCO_FREE_STEPS)
        print("mujoco free mean speed, error against its own limit: " +
              ", ".join(f"{h * 1e3:g} ms {100 * e:.2f} %" for h, e in errors_f.items()))
        if step_f is not None:
            settle = mujoco_free_settle_wall(mujoco, free_scenario, step_f, SPEED_TOLERANCE)
    free_errors, coarse_scenario = free_step_errors(args.duration)
    timers = {name: (lambda d=d: advance_wall(d, scenario, args.duration)) for name, d in diagrams.items()}
    timers["run_full"] = lambda: run_wall(scenario, "full", results)
    timers["run_periodic"] = lambda: run_wall(scenario, "periodic", results)
    timers["mujoco"] = lambda: mujoco_wall(scenario, args.duration)
    timers["mujoco_converged"] = lambda: None if step_m is None else mujoco_wall(scenario, args.duration, step_m)
    timers["free"] = lambda: free_run_wall(free_scenario, results)
    timers["free_steady"] = lambda: free_steady_wall(free_scenario, results)
    timers["run_steady"] = lambda: run_wall(free_scenario, "steady", results)
    timers["mujoco_free"] = lambda: mujoco_free_wall(free_scenario, args.duration)
    timers["free_coarse"] = lambda: free_run_wall(coarse_scenario, {})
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
    print(f"bare plant + servo PD      : {bare_rt:7.1f}× real time ({bare_wall / steps * 1e6:5.0f} µs per step; "
          f"driver.servo_pd: {scenario.driver.servo_pd}; SAP's PD actuators {wall['bare_sap'] / steps * 1e6:5.0f} µs)")
    print(f"bare + empty Python force  : {args.duration / empty_wall:7.1f}× real time ({empty_wall / steps * 1e6:5.0f} µs "
          f"per step); cost / bare {empty_wall / bare_wall:.2f}: the floor of any load computed in Python")
    print(f"full swim diagram          : {full_rt:7.1f}× real time ({full_wall / steps * 1e6:5.0f} µs per step); "
          f"cost full / bare {full_wall / bare_wall:.2f}")
    print(f"run(path='full') end to end: {full_run_rt:7.1f}× real time ({wall['run_full']:.3f} s)")
    print(f"run(path='periodic')       : {periodic_rt:7.1f}× real time ({wall['run_periodic']:.3f} s; tail simulated "
          f"{periodic.tail_simulated_s:.2f} s); mean thrust {periodic.mean_thrust_n * 1e3:.3f} mN vs full "
          f"{full.mean_thrust_n * 1e3:.3f} mN")
    print("mujoco ellipsoid fluid 1 ms: " + ("not run (mujoco not importable or not at the end)" if mujoco_rt is None
                                          else f"{mujoco_rt:7.1f}× real time ({wall['mujoco']:.3f} s); periodic / "
                                               f"mujoco {wall['run_periodic'] / wall['mujoco']:.2f}"))
    mujoco_converged_rt = None if wall["mujoco_converged"] is None else args.duration / wall["mujoco_converged"]
    print("mujoco at its converged step: " + ("not run" if mujoco_converged_rt is None else
                                           f"{step_m * 1e3:g} ms, {mujoco_converged_rt:7.1f}× real time "
                                           f"({wall['mujoco_converged']:.3f} s); periodic / mujoco "
                                           f"{wall['run_periodic'] / wall['mujoco_converged']:.2f}"))
    free_rt = args.duration / wall["free"]
    mujoco_free_rt = None if wall["mujoco_free"] is None else args.duration / wall["mujoco_free"]
    free = results["free"]
    print(f"free trevally, run() end to end: {free_rt:7.1f}× real time ({wall['free']:.3f} s); mean speed "
          f"{free.steady_speed_m_s * 100:.2f} cm/s at m = {free.virtual_mass_kg_m:.4g} kg/m")
    print("mujoco free base, 1 ms     : " + ("not run (mujoco not importable or not at the end)"
                                          if mujoco_free_rt is None else
                                          f"{mujoco_free_rt:7.1f}× real time ({wall['mujoco_free']:.3f} s; its "
                                          f"speed at the end {mujoco_free_wall.speed * 100:.1f} cm/s)"))
    steady = results["free_steady"]
    print(f"free steady path (settled) : {wall['free_steady']:.3f} s wall, {steady.speed_m_s * 100:.3f} cm/s, residual "
          f"{steady.residual_percent:.4f} %, {steady.periods_simulated:.2f} periods simulated ({steady.iterations} "
          "trials)")
    run_steady = results["steady"]
    print(f"run(path='steady')         : {wall['run_steady']:.3f} s wall end to end, {run_steady.steady_speed_m_s * 100:.3f} "
          f"cm/s ({run_steady.tail_simulated_s:.2f} s simulated of {run_steady.duration_s:g} s; the orbit repeated)")
    if wall["mujoco_free"] is not None:
        print(f"free from rest / mujoco free 1 ms: {wall['free'] / wall['mujoco_free']:.2f}")
    print(f"free settled speed, error against its own limit: shipped {free_errors['shipped_step_s'] * 1e3:.3g} ms "
          f"{free_errors['shipped']:+.3f} %, coarsest allowed {free_errors['coarse_step_s'] * 1e3:.3g} ms "
          f"{free_errors['coarse']:+.3f} % (order {free_errors['order']:.2f}); free from rest at the coarsest step: "
          f"{wall['free_coarse']:.3f} s" + ("" if wall["mujoco_free"] is None else
                                            f", / mujoco free 1 ms {wall['free_coarse'] / wall['mujoco_free']:.2f}"))
    print("mujoco free until settled  : " + ("not run" if settle is None else
                                          f"{settle[0]:.3f} s wall at {step_f * 1e3:g} ms, {settle[2]:.0f} s simulated, "
                                          f"{settle[1] * 100:.2f} cm/s; steady path / mujoco "
                                          f"{wall['free_steady'] / settle[0]:.2f}"))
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
                      "speed_error_percent": round(errors["steady_speed_m_s"], 3),
                      "mujoco_converged_step_s": step_m,
                      "mujoco_converged_rt": None if mujoco_converged_rt is None else round(mujoco_converged_rt, 2),
                      "mujoco_free_converged_step_s": step_f,
                      "mujoco_free_settle_wall_s": None if settle is None else round(settle[0], 3),
                      "free_steady_wall_s": round(wall["free_steady"], 3),
                      "bare_us_per_step": round(bare_wall / steps * 1e6, 1),
                      "full_us_per_step": round(full_wall / steps * 1e6, 1),
                      "periodic_wall_s": round(wall["run_periodic"], 3), "free_wall_s": round(wall["free"], 3),
                      "steady_run_wall_s": round(wall["run_steady"], 3),
                      "free_speed_error_percent": round(free_errors["shipped"], 4),
                      "free_coarse_step_s": round(free_errors["coarse_step_s"], 6),
                      "free_coarse_error_percent": round(free_errors["coarse"], 4),
                      "free_coarse_wall_s": round(wall["free_coarse"], 3)}))


if __name__ == "__main__":
    main()
