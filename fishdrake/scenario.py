"""The scenario schema: plain dataclasses loaded from YAML with Drake's ``yaml_load_typed``.

A scenario is read from a file, then a named child of it, then override text::

    scenario = load_scenario(scenario_name="butterfish", scenario_text="{duration_s: 10}")

The shipped file ``fishdrake/scenarios/species.yaml`` holds one scenario per species.
Every field's comment gives its unit; where the thesis is silent the default says why.
"""

import dataclasses
import functools
from dataclasses import dataclass, field
from typing import List, Optional, Union

import numpy as np
from pydrake.common.yaml import yaml_load_typed
from pydrake.systems.analysis import SimulatorConfig

from fishdrake.calibration_table import CALIBRATIONS
from fishdrake.servo import GOAL_RATE_RULES, SERVO_PD_FORMULATIONS, SERVO_SCHEMES
from fishdrake.hydrodynamics import DH_DT_READINGS, LOADS_KERNELS, THRUST_FORMS
from fishdrake import plausibility
from fishdrake import scenarios as scenarios_package
from fishdrake.kinematics import BASE_MODES
from fishdrake.sensors import LoadCellSensor, validate_sensor
from fishdrake.species import SPECIES_NAMES
from fishdrake.tail_design import DEFAULT_LINK_LENGTHS_M, TAIL_LENGTH_M
from fishdrake.drives import TRAJECTORY_KINDS, desired_trajectory

COUPLINGS = ("tethered", "free")
# The caudal servo's stiffness (70 N·m/rad) on its 4.5e-4 kg·m² link: ω_n ≈ 400 rad/s,
# so an explicit law is stable below ω_n·dt = 2 and accurate below ~1.
EXPLICIT_SERVO_MAX_STEP_S = 2e-3
IMPLICIT_SERVO_MAX_STEP_S = 1e-2
THRUST_SOURCES = ("load_cell", "lighthill")
CONTROLLERS = ("dynamixel", "pid")


@dataclass
class ServoConfig:
    """The scenario's ``servo`` section: the controller, the Table 3.3 gains in Dynamixel units, the
    derivative's time unit and how the P and D terms meet the plant."""
    controller: str = "dynamixel"  # "dynamixel": ServoPid in servo units; "pid": Drake PidController
    p_gains: List[int] = field(default_factory=lambda: [800, 800, 3000])  # Table 3.3 [Dynamixel units]
    i_gains: List[int] = field(default_factory=lambda: [0, 0, 0])  # Table 3.3
    d_gains: List[int] = field(default_factory=lambda: [0, 0, 250])  # Table 3.3
    derivative_time_unit_s: float = 1e-3  # time unit of the servo's ė (see fishdrake.servo) [s]
    # For "dynamixel": true → the P and D terms run as the plant's implicit PD actuators
    # (stable at 5 ms steps); false → ServoPid applies the whole law explicitly (≤ 2 ms).
    pd_in_plant: bool = True
    # SI gains for controller "pid" [N·m/rad, N·m/(rad·s), N·m·s/rad]; empty → converted
    # from the Dynamixel gains above.
    pid_kp: List[float] = field(default_factory=list)
    pid_ki: List[float] = field(default_factory=list)
    pid_kd: List[float] = field(default_factory=list)


@dataclass
class HydroConfig:
    """The scenario's ``hydro`` section: which loads act (thrust, drag), the thrust's form and ∂h/∂t
    reading, the virtual mass or its calibration, the drag coefficients, and the loads' kernel."""
    enable_thrust: bool = True
    enable_drag: bool = True
    # "thesis" (eq. 20, small amplitude, with ∂h/∂t), "full_w" (w = ∂h/∂t + U ∂h/∂x) or
    # "large_amplitude" (Lighthill 1971, T = m[w·ẏ_e − ½w² cos γ]; the tail reaches γ = 73°).
    thrust_form: str = "thesis"
    # How eq. (20)'s ∂h/∂t is read: "material" (the tip's own lateral velocity) or
    # "eulerian" (the rate at the tip's fixed abscissa, ẏ − tan γ·ẋ); hydrodynamics.DH_DT_READINGS.
    dh_dt_reading: str = "material"
    # How the simulated tail evaluates these loads each step: "compiled" (fishdrake.loads_kernel,
    # numba; the system's evaluation 2.7× cheaper) or "python" (the readable reference it is
    # tested against, within 1e-12).
    loads_kernel: str = "compiled"
    # The reactive force's lateral part at the trailing edge (Lighthill 1971, F_y = m(w u cos γ
    # − ½ w² sin γ), hydrodynamics.reactive_lateral_force), the same m as the thrust: true
    # (default) applies the reactive force as the vector it is, so a free body recoils from
    # it; false applies the thrust alone (the thesis, §3.2.2).
    lateral_reactive_force: bool = True
    # Virtual mass per length m [kg/m]; unset → m = C_m·πρb²/4 (eq. 21) with C_m from the
    # calibration below.
    virtual_mass_kg_m: Optional[float] = None
    # Where C_m comes from when virtual_mass_kg_m is unset (fishdrake.calibration_table):
    # "joint" (default: one C_m for every species, fitted on the three Table 5.1 means
    # together; each species' residual is printed), "per_species" (fitted on this species
    # alone: its mean reproduced by construction, labelled "fitted per species") or "eq21"
    # (C_m = beta, first principles).
    calibration: str = "joint"
    beta: float = 1.0  # added-mass coefficient of eq. (21) ("close to unity"), for calibration eq21
    water_density_kg_m3: float = 997.0  # Table 3.4
    # Eq. (19) coefficients (the thesis gives none): a link shell broadside ~ a bluff box;
    # axial parts are skin friction on the wetted area. The fin's normal force is the
    # reactive (Lighthill) term: an eq. (19) normal drag on the fin (a flat plate's 1.28)
    # would count it twice, and in an oncoming flow act as a large in-line damper; 0.
    link_normal_cd: float = 1.2
    link_axial_cd: float = 0.01
    fin_normal_cd: float = 0.0
    fin_axial_cd: float = 0.01


@dataclass
class SwimConfig:
    # m_b: not in Table 3.4. The body ahead of the tail (the free swimmer's forebody, which
    # carries the tail's own 1.19 kg on top); the built tail's mass (Table 4.1) stands in.
    """The scenario's ``swim`` section: the body's mass and Table 3.4's added masses, inertia and
    drag, the forebody of a free swimmer, the lateral (sway, yaw) dynamics and their damping, and
    the initial speed."""
    body_mass_kg: float = 1.1876
    X_am_kg: float = -0.0621  # Table 3.4
    Y_am_kg: float = -0.2299
    # Table 3.4 prints +1.0413e-4, the opposite sign to X_am and Y_am: added inertia would
    # then reduce J_bz. Taken with the sign of the added-mass convention (J_bz − N_am > J_bz).
    N_am_kg_m2: float = -1.0413e-4
    J_bz_kg_m2: float = 5.0797e-4
    drag_coefficient: float = 0.09
    reference_area_m2: float = 0.0102
    initial_speed_m_s: float = 0.0  # u at t = 0
    # Free coupling: the swimmer's base joint free in sway and yaw too (eq. 23-24), against
    # the body's cross-flow damping below (swim_dynamics); else surge only, as the thesis
    # (§3.2.3), the default. Free, the tail's recoil swings the trevally_free body by
    # ±0.2 rad and takes about 55 % of its speed at 60 s (docs/free_swimming.md).
    lateral_dynamics: bool = False
    # Sway and yaw damping the thesis does not give (Fossen's linear-plus-quadratic form):
    # the body ahead of the tail as a strip of length lateral_length_m and side area
    # lateral_area_m2 (an ellipse outline of eq. 28's ellipsoid: depth √(4 S_A/π)) centred
    # on the yaw axis, cross-flow drag coefficient cross_flow_cd (0 → no damping, the
    # thesis's model); the linear term equals the quadratic one at a cross-flow of
    # linear_damping_speed_m_s.
    cross_flow_cd: float = 1.0
    lateral_area_m2: float = 0.0226035
    lateral_length_m: float = 0.25254  # the body ahead of the tail: half the 505 mm fish
    linear_damping_speed_m_s: float = 0.25
    # Where eq. (22)-(24) hold, the body's centre of mass: this far ahead of the tail's base
    # (joint 1) [m]; the thesis is silent. The middle of the body ahead of the tail.
    center_of_mass_ahead_m: float = 0.12627


@dataclass
class TailConfig:
    """The scenario's ``tail`` section: link lengths, link height, fin chord and width [m]."""
    link_lengths_m: List[float] = field(default_factory=lambda: list(DEFAULT_LINK_LENGTHS_M))  # Table 4.1
    link_height_m: float = 0.05  # thesis silent
    fin_chord_m: float = 0.05  # thesis silent
    fin_width_m: float = 0.1886  # Table 4.1


@dataclass
class SimulatedTail:
    """The MultibodyPlant tail in its simulated tank."""

    time_step_s: float = 5e-3  # discrete plant step [s] (≤ 2 ms with servo.pd_in_plant false)
    # How the servo law meets the discrete step (fishdrake.controllers, "How the servo law
    # meets Drake's discrete plant"): the goal is read this many steps ahead; unset → 1 for
    # the plant's implicit PD (it holds q[k+1] to the goal), 0 for an explicit controller.
    command_lead_steps: Optional[float] = None
    servo_scheme: str = "trapezoidal"  # "trapezoidal" (2nd order, the default) or "implicit" (backward Euler)
    # How the plant solves the servos' P and D (fishdrake.controllers, "The same law without a
    # constraint solve"): "damping" (implicit joint damping + a feed-forward, the same equations
    # below the effort clamp; a run that reaches the clamp is redone with "sap") or "sap" (SAP's
    # clamped PD actuators).
    servo_pd: str = "damping"
    # true → ``simulate.run`` shortens the step to the nearest whole fraction of the drive's
    # period (T/⌈T/h⌉, at most 1/M shorter for M steps per period), so every period is
    # sampled at the same phases and a periodic motion repeats sample for sample.
    commensurate_step: bool = True
    # The step is also shortened so that a period holds at least this many steps (0 → no
    # floor): the load cell's mean is a small difference (Lighthill − the links' drag) that
    # magnifies the motion's discretization error, which grows with ω·h (tests/test_convergence.py).
    min_steps_per_period: int = 400
    goal_rate: str = "bdf2"  # the servo's θ̇_d from the goals: "bdf2" (2nd order, same instant) or "backward"
    load_velocity_extrapolation: float = 0.5  # loads at v + c·(v − v_prev): the state's own instant


@dataclass
class HardwareTail:
    """The rig: servos on a Dynamixel bus and the load cell (``fishdrake.hardware``)."""

    rig_config: str = ""  # path of the rig YAML (hw/rig.yaml); empty → the shipped default
    port: str = ""  # serial device of the servo bus; empty → the rig file's
    control_period_s: float = 0.025  # one sync write + one sync read per period [s]; ~21 ms at 57600 baud


@dataclass
class HarmonicDriveConfig:
    """A harmonic drive of eq. (3), θ_i = offset_i + A_i sin(2π f t + φ_i), in place of the
    species' Table 5.1 drive (``trajectory: harmonic``): one amplitude and phase per joint
    [deg], one frequency [Hz]; ``offsets_deg`` empty means zero."""

    amplitudes_deg: List[float] = field(default_factory=list)
    phases_deg: List[float] = field(default_factory=list)
    frequency_hz: float = float("nan")  # must be given
    offsets_deg: List[float] = field(default_factory=list)


@dataclass
class Scenario:
    """One run: the species and its drive, the tail, the servos, the water's loads, the swim model
    and its coupling to the tail, the load cell, the driver (simulated tail or rig), the duration
    and logging. Loaded from YAML with ``load_scenario``; every field is checked by
    ``validate_scenario``."""
    species: str = "trevally"  # one of fishdrake.species.SPECIES_NAMES
    trajectory: str = "harmonic"  # "harmonic": Table 5.1's drive; "wave": the discretized body wave
    discretization_base: str = "follow"  # for trajectory "wave": "follow" or "pinned" (kinematics)
    amplitude_scale: float = 1.0  # multiplies every drive amplitude
    frequency_hz: Optional[float] = None  # replaces the drive's frequency when set [Hz]
    drive: Optional[HarmonicDriveConfig] = None  # a drive of your own instead of Table 5.1's (harmonic only)
    duration_s: float = 60.0  # simulated time [s]; the swim speed needs ~3 time constants
    ramp_s: float = 1.0  # smooth start of the drive [s]
    coupling: str = "tethered"  # "tethered" (thesis: U = 0 at the tail) or "free" (U fed back)
    thrust_source: str = "load_cell"  # what drives the swim dynamics: the rig's load cell or Lighthill's T
    log_period_s: float = 0.01  # logger sampling [s]; 100 Hz (the thesis's load cell gave 10 Hz)
    driver: Union[SimulatedTail, HardwareTail] = field(default_factory=SimulatedTail)
    tail: TailConfig = field(default_factory=TailConfig)
    servo: ServoConfig = field(default_factory=ServoConfig)
    hydro: HydroConfig = field(default_factory=HydroConfig)
    swim: SwimConfig = field(default_factory=SwimConfig)
    # How the rig's load cell reports the reaction (fishdrake.sensors): Table 5.1's
    # max/min are compared with this sensed signal.
    load_cell: LoadCellSensor = field(default_factory=LoadCellSensor)


def _choice(name, value, allowed):
    if value not in allowed:
        raise ValueError(f"{name} = {value!r} is not allowed; choose one of {', '.join(map(str, allowed))}")


def _positive(name, value):
    if value is None or not np.isfinite(value) or value <= 0:
        raise ValueError(f"{name} = {value!r} must be a finite number > 0")


def _validate_drive(scenario):
    drive, n = scenario.drive, len(scenario.tail.link_lengths_m)
    if scenario.trajectory != "harmonic":
        raise ValueError(f"drive is a harmonic drive: it needs trajectory: harmonic, not {scenario.trajectory!r}")
    _positive("drive.frequency_hz", drive.frequency_hz)
    for name in ("amplitudes_deg", "phases_deg", "offsets_deg"):
        values = getattr(drive, name)
        if name == "offsets_deg" and not values:
            continue
        if len(values) != n:
            raise ValueError(f"drive.{name} has {len(values)} values for {n} links; give one per joint")
        for i, value in enumerate(values):
            if not np.isfinite(value) or (name == "amplitudes_deg" and value < 0):
                raise ValueError(f"drive.{name}[{i}] = {value!r} must be a finite number"
                                 f"{' ≥ 0' if name == 'amplitudes_deg' else ''}")


def validate_scenario(scenario):
    """Raises ValueError naming the first bad field, before anything is built or moved."""
    _choice("species", scenario.species, SPECIES_NAMES)
    _choice("trajectory", scenario.trajectory, TRAJECTORY_KINDS)
    _choice("discretization_base", scenario.discretization_base, BASE_MODES)
    _choice("coupling", scenario.coupling, COUPLINGS)
    _choice("thrust_source", scenario.thrust_source, THRUST_SOURCES)
    _choice("servo.controller", scenario.servo.controller, CONTROLLERS)
    _choice("hydro.thrust_form", scenario.hydro.thrust_form, THRUST_FORMS)
    _choice("hydro.dh_dt_reading", scenario.hydro.dh_dt_reading, DH_DT_READINGS)
    _choice("hydro.loads_kernel", scenario.hydro.loads_kernel, LOADS_KERNELS)
    _choice("hydro.calibration", scenario.hydro.calibration, CALIBRATIONS)
    _positive("duration_s", scenario.duration_s)
    _positive("log_period_s", scenario.log_period_s)
    if not np.isfinite(scenario.amplitude_scale) or scenario.amplitude_scale < 0:
        raise ValueError(f"amplitude_scale = {scenario.amplitude_scale!r} must be finite and ≥ 0")
    if scenario.frequency_hz is not None:
        _positive("frequency_hz", scenario.frequency_hz)
    if scenario.drive is not None:
        _validate_drive(scenario)
    if not np.isfinite(scenario.ramp_s) or scenario.ramp_s < 0:
        raise ValueError(f"ramp_s = {scenario.ramp_s!r} must be finite and ≥ 0")
    if isinstance(scenario.driver, SimulatedTail):
        _positive("driver.time_step_s", scenario.driver.time_step_s)
        _choice("driver.goal_rate", scenario.driver.goal_rate, GOAL_RATE_RULES)
        _choice("driver.servo_scheme", scenario.driver.servo_scheme, SERVO_SCHEMES)
        _choice("driver.servo_pd", scenario.driver.servo_pd, SERVO_PD_FORMULATIONS)
        steps = scenario.driver.min_steps_per_period
        if int(steps) != steps or not 0 <= steps <= 100000:
            raise ValueError(f"driver.min_steps_per_period = {steps!r} must be a whole number in 0…100000")
        lead = scenario.driver.command_lead_steps
        if lead is not None and not (np.isfinite(lead) and 0 <= lead <= 4):
            raise ValueError(f"driver.command_lead_steps = {lead!r} must be a number of steps in 0…4 "
                             "(or unset for the controller's own lead)")
        explicit = scenario.servo.controller == "pid" or not scenario.servo.pd_in_plant
        limit = EXPLICIT_SERVO_MAX_STEP_S if explicit else IMPLICIT_SERVO_MAX_STEP_S
        if scenario.driver.time_step_s > limit:
            raise ValueError(
                f"driver.time_step_s = {scenario.driver.time_step_s} s is too coarse for the "
                f"{'explicit' if explicit else 'implicit'} servo loop; use ≤ {limit} s")
    if scenario.log_period_s > scenario.duration_s:
        raise ValueError(f"log_period_s = {scenario.log_period_s:g} s is longer than the run "
                         f"(duration_s = {scenario.duration_s:g} s): nothing would be logged; use ≤ duration_s")
    n = len(scenario.tail.link_lengths_m)
    if n == 0:
        raise ValueError("tail.link_lengths_m is empty: the tail needs at least one link")
    for i, length in enumerate(scenario.tail.link_lengths_m):
        _positive(f"tail.link_lengths_m[{i}] (link {i + 1})", length)
    total = float(sum(scenario.tail.link_lengths_m))
    if total > TAIL_LENGTH_M * (1 + 1e-9):
        raise ValueError(f"tail.link_lengths_m add up to {total * 1e3:.2f} mm: they must fit the "
                         f"{TAIL_LENGTH_M * 1e3:.2f} mm tail (Table 4.1)")
    for name in ("link_height_m", "fin_chord_m", "fin_width_m"):
        _positive(f"tail.{name}", getattr(scenario.tail, name))
    if scenario.tail.fin_chord_m > scenario.tail.link_lengths_m[-1]:
        raise ValueError(f"tail.fin_chord_m = {scenario.tail.fin_chord_m} m is longer than the last link "
                         f"({scenario.tail.link_lengths_m[-1]} m); use ≤ {scenario.tail.link_lengths_m[-1]}")
    for name in ("link_normal_cd", "link_axial_cd", "fin_normal_cd", "fin_axial_cd"):
        value = getattr(scenario.hydro, name)
        if not np.isfinite(value) or value < 0:
            raise ValueError(f"hydro.{name} = {value!r} must be a finite number ≥ 0")
    for name in ("p_gains", "i_gains", "d_gains"):
        gains = getattr(scenario.servo, name)
        if len(gains) != n:
            default = f" (the default is Table 3.3's {len(getattr(ServoConfig(), name))} for the 3-link tail)" \
                if gains == getattr(ServoConfig(), name) else ""
            raise ValueError(f"servo.{name} has {len(gains)} values for {n} links{default}: give one per joint "
                             f"(servo: {{p_gains: [...], i_gains: [...], d_gains: [...]}}, {n} each)")
    if scenario.hydro.virtual_mass_kg_m is not None and not scenario.hydro.virtual_mass_kg_m >= 0:
        raise ValueError(f"hydro.virtual_mass_kg_m = {scenario.hydro.virtual_mass_kg_m!r} must be ≥ 0")
    validate_sensor(scenario.load_cell)
    _positive("hydro.beta", scenario.hydro.beta)
    _positive("hydro.water_density_kg_m3", scenario.hydro.water_density_kg_m3)
    _positive("swim.body_mass_kg", scenario.swim.body_mass_kg)
    return plausibility.check_scenario(scenario)  # well-formed, and this rig's (units)


# What a simulated run holds in memory, measured (peak RSS of `fishdrake simulate` at 60 s
# and 600 s, the defaults): ~3.9 kB per logged sample (the loggers, their copies, the
# derived signals and the summary's arrays) plus ~0.25 kB per plant step of the
# every-step log of a tethered run simulated in full.
BYTES_PER_LOG_SAMPLE = 4000
BYTES_PER_RAW_STEP = 250
#: The most a run's logs may take [bytes]; a longer run is refused before it starts.
RUN_MEMORY_BUDGET_BYTES = 4 * 2**30


def run_memory_bytes(scenario, full=True):
    """The memory [bytes] a simulated run of ``scenario`` needs for its logs (an estimate
    from ``BYTES_PER_LOG_SAMPLE`` and ``BYTES_PER_RAW_STEP``); ``full``: the tail simulated
    for the whole duration (the periodic path logs only until periodic)."""
    samples = scenario.duration_s / scenario.log_period_s
    steps = scenario.duration_s / scenario.driver.time_step_s if (
        full and isinstance(scenario.driver, SimulatedTail)) else 0.0
    return samples * BYTES_PER_LOG_SAMPLE + steps * BYTES_PER_RAW_STEP


def peak_joint_speeds_rad_s(trajectory):
    """Each joint's peak commanded speed [rad/s] of a drive (``drives.desired_trajectory``):
    2π f_i A_i for a harmonic drive, the sampled peak of θ̇ for a discretized wave."""
    if hasattr(trajectory, "amplitudes_rad"):
        return 2 * np.pi * np.asarray(trajectory.frequency_hz, dtype=float) * np.abs(trajectory.amplitudes_rad)
    return np.abs(trajectory.theta_dot).max(axis=0)


def check_run_limits(scenario, max_joint_speed_rad_s=None, memory_budget_bytes=RUN_MEMORY_BUDGET_BYTES,
                     full=True):
    """Refuses, before anything is built, a simulated run the servos or the memory cannot
    hold, naming the bound:

    * a drive that asks a joint for more than the XM430-W350's no-load speed
      (``servo.NO_LOAD_SPEED_RAD_S``, 4.82 rad/s = 46 rpm at 12 V; the servo cannot follow
      it, and the run's thrust and speed would be those of a tail that lags its command),
      with the highest frequency at the drive's amplitudes;
    * a run whose logs need more than ``memory_budget_bytes`` (``run_memory_bytes``),
      with the longest duration at its log period.

    Returns the scenario."""
    from fishdrake import servo

    limit = servo.NO_LOAD_SPEED_RAD_S if max_joint_speed_rad_s is None else max_joint_speed_rad_s
    trajectory = desired_trajectory(scenario)
    peaks = peak_joint_speeds_rad_s(trajectory)
    worst = int(np.argmax(peaks))
    if peaks[worst] > limit * (1 + 1e-9):
        frequency = 1.0 / trajectory.period_s
        raise ValueError(
            f"the drive asks joint {worst + 1} for {peaks[worst]:.3g} rad/s at its peak ({frequency:g} Hz); the "
            f"XM430-W350 turns at most {limit:.2f} rad/s (no-load speed, 46 rpm at 12 V), so it could not follow "
            f"and the figures would be a lagging tail's; at these amplitudes use frequency_hz ≤ "
            f"{frequency * limit / peaks[worst]:.3g} Hz (or a smaller amplitude_scale)")
    need = run_memory_bytes(scenario, full)
    if need > memory_budget_bytes:
        per_second = need / scenario.duration_s
        raise ValueError(
            f"duration_s = {scenario.duration_s:g} s would need ~{need / 2**30:.3g} GiB of logs at log_period_s = "
            f"{scenario.log_period_s:g} s; the limit is {memory_budget_bytes / 2**30:g} GiB "
            f"(fishdrake.scenario.RUN_MEMORY_BUDGET_BYTES), so use duration_s ≤ "
            f"{memory_budget_bytes / per_second:.0f} s or a longer log_period_s")
    return scenario


def default_scenarios_path():
    """The shipped scenario file (``fishdrake/scenarios/species.yaml``)."""
    return scenarios_package.default_path()


def load_scenario(filename=None, scenario_name=None, scenario_text="{}"):
    """Scenario from ``filename`` (default: the shipped species file), its child
    ``scenario_name`` (default: the whole document, or "trevally" for the shipped file),
    then the YAML overrides in ``scenario_text``. Every mistake — a missing file, bad YAML,
    an unknown scenario name or field, a duplicate key, a value of the wrong type or not
    finite — raises ValueError naming the file, the key and what is allowed, before
    anything is built."""
    import pathlib

    from fishdrake.schema_check import check, read_yaml, read_yaml_file

    if filename is None:
        filename = default_scenarios_path()
        scenario_name = scenario_name or "trevally"
    path = pathlib.Path(filename)
    if not path.is_file():
        raise ValueError(f"{filename}: {'is a directory, not' if path.is_dir() else 'there is no'} scenario file")
    try:
        text = read_yaml_file(path, str(filename))
    except (OSError, UnicodeDecodeError) as error:
        raise ValueError(f"{filename}: cannot be read as a scenario file ({error})") from None
    root = read_yaml(text, filename)
    if root is None:
        raise ValueError(f"{filename}: the file is empty (or only comments); a scenario file holds the fields "
                         "of one scenario (e.g. `species: trevally`) or named scenarios, each a mapping of fields")
    fields = [f.name for f in dataclasses.fields(Scenario)]
    rig_keys = {"port", "baud", "joints"}
    if isinstance(root, dict) and rig_keys <= set(root):
        raise ValueError(f"{filename}: this is a rig file (it has {', '.join(sorted(rig_keys))}), not a scenario; "
                         "drive the rig with `python hw/run_tail.py --rig FILE`, and give `--scenario` a scenario "
                         "file (`fishdrake scenarios` lists the shipped ones)")
    if scenario_name is not None:
        if not isinstance(root, dict) or scenario_name not in root:
            available = ", ".join(map(str, root)) if isinstance(root, dict) else "none (the file is not a mapping)"
            raise ValueError(f"{filename}: no scenario named {scenario_name!r}; available: {available}")
        check(root[scenario_name] or {}, Scenario, f"{filename} [{scenario_name}]")
    else:
        if isinstance(root, dict) and root and not set(root) & set(fields) and all(
                isinstance(v, dict) or v is None for v in root.values()):
            raise ValueError(f"{filename} holds the scenarios {', '.join(map(str, root))}: choose one "
                             "(--scenario-name NAME)")
        check(root or {}, Scenario, filename)
    check(read_yaml(scenario_text, "the overrides") or {}, Scenario, "the overrides")
    if scenario_name is not None and root[scenario_name] is None:
        scenario = Scenario()  # `name:` with nothing under it: the defaults
    elif scenario_name is not None:
        scenario = yaml_load_typed(schema=Scenario, filename=filename, child_name=scenario_name,
                                   defaults=Scenario())
    else:
        scenario = yaml_load_typed(schema=Scenario, filename=filename, defaults=Scenario())
    scenario = yaml_load_typed(schema=Scenario, data=scenario_text, defaults=scenario)
    try:
        return validate_scenario(scenario)
    except ValueError as error:
        where = f"{filename} [{scenario_name}]" if scenario_name is not None else str(filename)
        raise ValueError(f"{where}: {error}") from None


#: Fields that leave a tethered run's periodic mean thrust as it is (how long it runs and
#: is logged, what the load cell and the swim model make of it); any other difference from
#: the shipped species scenario is a different model than the one its m was fitted for.
FIT_NEUTRAL_FIELDS = ("duration_s", "ramp_s", "log_period_s", "thrust_source", "swim", "load_cell")


def tethered_twin(scenario):
    """``scenario`` on the rig (coupling tethered, U = 0), for its tethered datum (the mean
    load-cell thrust a virtual mass is fitted to). A free scenario's step choices are for
    its mean speed (``trevally_free`` ships 200 steps per period); the tethered mean is a
    small difference that needs the tethered floor, so its twin's plant step is at most
    ``SimulatedTail``'s default and its period holds at least the default's
    ``min_steps_per_period``."""
    twin = dataclasses.replace(scenario, coupling="tethered")
    if scenario.coupling != "free" or not isinstance(scenario.driver, SimulatedTail):
        return twin
    default, driver = SimulatedTail(), scenario.driver
    return dataclasses.replace(twin, driver=dataclasses.replace(
        driver, time_step_s=min(driver.time_step_s, default.time_step_s),
        min_steps_per_period=max(driver.min_steps_per_period, default.min_steps_per_period)))


def commensurate_scenario(scenario):
    """``scenario`` with its plant step shortened to T/M for a single-period drive of
    period T, M = max(⌈T/h⌉, ``min_steps_per_period``) (``SimulatedTail.commensurate_step``),
    else ``scenario`` itself. The summary reports the step that ran (``RunSummary.time_step_s``)."""
    driver = scenario.driver
    if not isinstance(driver, SimulatedTail) or not driver.commensurate_step:
        return scenario
    frequencies = np.unique(np.atleast_1d(getattr(desired_trajectory(scenario), "frequency_hz", 0.0)))
    if frequencies.size != 1 or not frequencies[0] > 0:
        return scenario
    period = 1.0 / float(frequencies[0])
    steps = max(int(np.ceil(period / driver.time_step_s - 1e-9)), int(driver.min_steps_per_period))
    step = period / steps
    if abs(step - driver.time_step_s) <= 1e-12 * driver.time_step_s:
        return scenario
    return dataclasses.replace(scenario, driver=dataclasses.replace(driver, time_step_s=step))


def simulator_config(scenario):
    """Fixed-step second-order integration of the continuous swim state (when it runs in
    the loop), one step per plant step; the plant and servo are discrete at that period.
    The rig has no plant step: its control period paces the loop."""
    driver = scenario.driver
    dt = driver.time_step_s if isinstance(driver, SimulatedTail) else driver.control_period_s
    return SimulatorConfig(integration_scheme="runge_kutta2", max_step_size=dt, use_error_control=False,
                           target_realtime_rate=0.0, publish_every_time_step=False)


def calibration_scenario(species, model):
    """The tethered scenario ``species`` is calibrated on under ``model`` = (thrust form,
    ∂h/∂t reading, link C_D): the shipped species scenario with the model's three fields and
    m unset. Raises ValueError without a shipped scenario."""
    shipped = load_scenario(scenario_name=species)
    form, reading, cd = model
    return dataclasses.replace(shipped, hydro=dataclasses.replace(
        shipped.hydro, thrust_form=form, dh_dt_reading=reading, link_normal_cd=float(cd), virtual_mass_kg_m=None))


@functools.lru_cache(maxsize=None)
def _fit_scenario(species, model):
    """(``calibration_scenario``, as it runs), read once per process."""
    fit = calibration_scenario(species, model)
    return fit, commensurate_scenario(fit)


def virtual_mass_fit_differences(scenario):
    """Why ``scenario``'s mean thrust is not a datum of its own calibration: a list of
    phrases, empty when it is. A run whose m is the calibration's (``hydro.virtual_mass_kg_m``
    unset, ``hydro.calibration`` joint or per_species, the model in the shipped table) and
    whose every field but ``FIT_NEUTRAL_FIELDS`` is that of its species' tethered Table 5.1
    scenario reproduces a number its calibration was fitted on: per species exactly (fitted),
    jointly up to the residual printed with it. Any other run (another drive, coupling, tail,
    servo, hydrodynamics or step) is a prediction."""
    from fishdrake.calibration_table import load_table, model_of

    hydro = scenario.hydro
    if hydro.virtual_mass_kg_m is not None:
        return [f"m = {hydro.virtual_mass_kg_m:g} kg/m is set, not calibrated"]
    if hydro.calibration == "eq21":
        return ["m is eq. (21)'s, from first principles"]
    if model_of(hydro) not in load_table():
        return ["the shipped calibration has no fit of this model"]
    try:
        fit, as_run = _fit_scenario(scenario.species, model_of(hydro))
    except ValueError:
        return [f"no shipped {scenario.species} scenario to compare with"]
    # A free run's tethered datum runs at the tethered twin's step (``tethered_twin``), and
    # the loads kernel is how the loads are computed, not which (they agree to 1e-12).
    probe = dataclasses.replace(scenario, driver=tethered_twin(scenario).driver, hydro=dataclasses.replace(
        hydro, loads_kernel=HydroConfig.loads_kernel, calibration=fit.hydro.calibration))
    return [f"{f.name} differs" for f in dataclasses.fields(Scenario)
            if f.name not in FIT_NEUTRAL_FIELDS and getattr(probe, f.name) != getattr(fit, f.name)
            and getattr(probe, f.name) != getattr(as_run, f.name)]


def calibration_label(scenario):
    """What the run's mean thrust is: "fitted per species" (its own species' fit reproduced
    by construction), "joint fit" (a datum of the three-species fit: its miss is that fit's
    residual, not a test) or "" (a prediction)."""
    if virtual_mass_fit_differences(scenario):
        return ""
    return "fitted per species" if scenario.hydro.calibration == "per_species" else "joint fit"


def with_species(scenario, species):
    """``scenario`` for another species, resolved as ``--species`` resolves it: the species
    brings its Table 5.1 drive (``species``); a calibrated virtual mass (``hydro.calibration``:
    the joint fit is every species' one coefficient, ``per_species`` the new species' own
    fit) follows by itself, and a virtual mass the user set is kept."""
    _choice("species", species, SPECIES_NAMES)
    return validate_scenario(dataclasses.replace(scenario, species=species))


def scenario_names(filename=None):
    """The scenario names of ``filename`` (default: the shipped file)."""
    return scenarios_package.names(filename)


def with_changes(scenario, **changes):
    """A copy of ``scenario`` with top-level fields replaced, validated."""
    return validate_scenario(dataclasses.replace(scenario, **changes))
