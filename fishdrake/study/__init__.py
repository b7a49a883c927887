"""The link-length design study under the servos' limits (extends thesis §3.1.2).

The thesis optimized the link lengths of its 3-link tail for the error area S_sum (eq. 7)
alone and remarked that more links follow the wave better but load the servos more. This
study answers that for N = 2…6 and each species:

1. Wave-following chain (the thesis's method, ``fishdrake.linkopt``): the lengths that
   minimize S_sum for a chain whose joints lie on the wave; its joint motion (the
   discretized wave) is checked against the servos.
2. S_sum optimum under the servos (``MathematicalProgram``, "drivable opt."): lengths L
   and the joints' harmonic amplitudes A_i and phases φ_i of eq. (3),
   θ_i = A_i sin(2π f t + φ_i), at the species' frequency f, minimizing S_sum.
3. The design question where the servos bind: with the frequency free as well, the most
   Lighthill mean thrust (eq. 20, U = 0: the tethered rig) subject to S_sum ≤ ε, for ε
   spread between the S_sum optimum's and the unbounded thrust optimum's S_sum
   (an ε-constraint Pareto front), and the fastest free swimmer (``measures.swimming_speed``).

Every optimum is subject to

    Σ L_i = L_tail,  L_i ≥ L_min,i,  0 ≤ A_i ≤ joint range,  f in [f_lo, f_hi],
    |γ_i(t_k)| ≤ γ_max (γ_i = θ_1 + … + θ_i, every link heading downstream),
    |τ_i(t_k)|/τ_stall + |θ̇_i(t_k)|/ω_no-load ≤ 0.99 at K samples t_k of a period
    (the XM430's torque–speed line, as its two smooth faces τ/τ_stall ± θ̇/ω₀ ∈ [−0.99, 0.99]),

with τ(t) the joint torques of the pinned tail in water from ``planar_dynamics``: the
closed-form planar inverse dynamics of the tail of ``make_tail_urdf`` (zero joint
damping), each link's and the fin's quadratic drag (eq. 19 on the simulation's panels)
and Lighthill's thrust at the tip (eq. 20, U = 0). ``TailLoads`` computes the same
torques with ``MultibodyPlant.CalcInverseDynamics``; the tests hold the two to 1e-8.
The planar model carries forward-mode derivatives, so SNOPT gets exact Jacobians of the
torques, the thrust and S_sum (``driven_s_sum_gradient``). For each optimum,
``binding_constraints`` lists the constraints within ACTIVE_TOLERANCE of their bound.

Predicted thrust: eq. (20)'s period mean of the tip's lateral velocity squared (U = 0);
net thrust: that minus the panels' mean drag along x (what the tethered load cell reads
over a period). Predicted speed: the free swimmer's, at its own speed U
(``measures.swimming_speed``): the tail's forward force on its base with the water
streaming past it at U (the panels' eq. 19 drag and the tip's reactive force at U, the
same force model as ``simulate``'s free runs; ``planar_dynamics.chain_inverse_dynamics``'s
``flow_x``) drives eq. (22)'s periodic surge of the forebody and the tail together, and U is
the fixed point of that surge's period mean (the mean balance ⟨T(U) − D_tail(U)⟩ =
½ρ C_D S_A⟨u|u|⟩ with the body's surge swing in it). The tethered rig's speed, eq. (22)'s
periodic surge under the load cell's force at U = 0, is reported beside it
(``DesignCheck.tethered_speed_m_s``): the tethered validation compares that one. The motion
is the servos' response to the command (``servo_model.servo_response``: the first
harmonic the design sets and the servos' answer to the effort's higher harmonics), from
the tethered loads. The speed optimum maximizes the swimming speed with its exact
gradient (the implicit function theorem on U = S(U)), not the net thrust.
``validate_design`` runs an optimum through ``simulate.run`` (tethered) and
``steady_state.settle_free_speed`` (the free swim diagram) and compares.

Choices where the thesis is silent (parameters with defaults):
  * Base: "pinned" (the rig's fixed axis) for every design and S_sum.
  * S_sum of a chain beating at f is measured against the wave at equal phase of the beat
    (the wave run at f: eq. 4–6 depend on t only through 2π f t), so S_sum is a shape
    measure and does not depend on f.
  * Joint torque is the load the servo must deliver at its output: zero joint damping (the
    simulation's damping stands for the motor's own torque–speed slope).
  * Link lengths: every link ≥ the servo's 46.5 mm, and the last ≥ the simulated fin's 50 mm
    chord + 1.5 mm of shell (``lower_link_bounds``).
  * Frequency bounds: DEFAULT_FREQUENCY_FACTORS = 0.5–2 × the species' frequency.
  * Headings: DEFAULT_MAX_HEADING_RAD = 75° (S_sum's x span vanishes at 90°).
  * Amplitudes ≥ MIN_AMPLITUDE_RAD = 1e-6 rad: an idle joint's link lying exactly on a
    straight stretch of the wave would put |h − g| at its kink.
  * Front: DEFAULT_PARETO_FRACTIONS of the S_sum range between the front's ends.
  * Samples: K = ``samples`` per period for the constraints, at 0.99 of the line so a peak
    between samples stays on it; the verdicts use 4 K samples, and where the line is still
    exceeded there the solve is repeated with the sampled bound tightened (LINE_RETRIES).
  * The swimming speed (``measures.swimming_speed``): the surge-only free swimmer (sway
    and yaw held, as the thesis's eq. 22 and the free validation run), its surge mass the
    forebody's m_b − X_am plus the tail's own mass (``free_swim_params``); the motion is the
    servos' response to the tethered loads; the tail's force a quadratic in u about U from
    U ± SURGE_FLOW_STEP_M_S = 0.05 m/s, held beyond ± SURGE_FLOW_RANGE_M_S = 0.3 m/s.
  * Validation: a tethered run lasts at least SETTLE_TIME_CONSTANTS = 4 surge time
    constants past its ramp; the free run at FREE_VALIDATION_STEPS_PER_PERIOD = 200 steps per
    period, settled to FREE_VALIDATION_TOLERANCE = 1e-4 of its speed, started at the study's.

Solver: SNOPT (``pydrake.solvers.SnoptSolver``) when available, else IPOPT. Any status
other than a solution is kept with its design and printed as a warning by
``fishdrake study links`` and ``format_study``. The solves run in two stages (``solve``):
the strategy on the command's first harmonic alone, then a polish of each design it keeps
on the servos' full response.

The package, in the order of the design:
  * ``models``: the servos' limits and the tail's loads in water (``PlanarTail``, checked
    against the ``MultibodyPlant`` of ``TailLoads``); ``water_params`` is the one place
    the water model is chosen.
  * ``measures``: the joint motion, S_sum and its exact gradient, the servo check.
  * ``problem``: the decision vector, its bounds, the functions of it with exact
    Jacobians (``DesignProblem``) and what binds at a solution.
  * ``designs``: what a solve returns (``OptimalDesign``, ``DesignResult``).
  * ``servo_model``: the servos' closed loop: the command that produces a motion.
  * ``solve``: the programs and the order of the solves (fronts, warm starts, retries).
  * ``validation``: the optima in the swim diagram.
  * ``report`` and ``plots``: tables and figures.
"""

from fishdrake.study.designs import MATCH_S_SUM_M2, DesignResult, OptimalDesign
from fishdrake.study.measures import (LINE_TOLERANCE, DesignCheck, JointTrajectory, chain_s_sum, check_drive,
                                      check_trajectory, driven_s_sum, driven_s_sum_gradient, harmonic_trajectory,
                                      shape_drive, wave_trajectory)
from fishdrake.study.models import (DEFAULT_LINE_MARGIN, PlanarTail, ServoLimits, TailLoads, calibration_virtual_masses,
                                   study_virtual_mass, water_params)
from fishdrake.study.plots import plot_front, plot_study
from fishdrake.study.problem import (ACTIVE_TOLERANCE, CONSTRAINT_TORQUE_FRACTION, DEFAULT_FREQUENCY_FACTORS,
                                     DEFAULT_JOINT_RANGE_RAD, DEFAULT_MAX_HEADING_RAD, DEFAULT_MIN_JOINT_PITCH_M,
                                     LAST_LINK_SHELL_M,
                                     LENGTH_UNIT_M, MIN_AMPLITUDE_RAD, DesignProblem, binding_constraints,
                                     kinematic_optimum, lower_link_bounds)
from fishdrake.study.report import format_answer, format_study, front_table, study_table, validation_table
from fishdrake.study.answer import short_binding
from fishdrake.study.solve import (CHECK_OVERSAMPLING, DEFAULT_MAJOR_ITERATIONS, DEFAULT_PARETO_FRACTIONS,
                                   DEFAULT_S_SUM_BUDGET_FACTOR, S_SUM_BUDGET_FLOOR_M2, SENSITIVITY_MARGIN_STEP, SENSITIVITY_PITCH_STEP_M,
                                   LINE_RETRIES, STUDY_LINK_COUNTS, optimize_design, solve_count)
from fishdrake.study.batch import link_study
from fishdrake.study.validation import (DEFAULT_VALIDATION_DURATION_S, validation_gains, VALIDATION_BODY_GAINS, VALIDATION_TIP_GAINS,
                                        VALIDATION_TOLERANCE, Validation, validate_design, validate_study,
                                        validation_scenario)
from fishdrake.study.answer import (DEFAULT_IDLE_JOINT_RAD, DEFAULT_RECOMMENDATION, EXTRAPOLATION_FACTOR, effective_links,
                                   front_knee, idle_joints, links_paragraph, recommended_designs, recommended_table)
from fishdrake.study.records import from_record, to_record
from fishdrake.study.outputs import design_rows, stored_study, validation_rows, write_outputs
from fishdrake.study.servo_model import (BACK_EMF_NM_S, DEFAULT_BODY_GAINS, DEFAULT_TIP_GAINS, command_phasor,
                                        default_gains, effort_harmonic_residual, servo_command, servo_response,
                                        si_gains)

__all__ = [
    "DEFAULT_IDLE_JOINT_RAD", "DEFAULT_LINE_MARGIN", "DEFAULT_MIN_JOINT_PITCH_M", "DEFAULT_S_SUM_BUDGET_FACTOR",
    "EXTRAPOLATION_FACTOR", "S_SUM_BUDGET_FLOOR_M2", "SENSITIVITY_MARGIN_STEP", "SENSITIVITY_PITCH_STEP_M", "calibration_virtual_masses",
    "effective_links", "front_knee", "idle_joints",
    "ACTIVE_TOLERANCE", "BACK_EMF_NM_S", "CHECK_OVERSAMPLING", "CONSTRAINT_TORQUE_FRACTION", "DEFAULT_BODY_GAINS",
    "DEFAULT_FREQUENCY_FACTORS", "DEFAULT_JOINT_RANGE_RAD", "DEFAULT_MAJOR_ITERATIONS", "DEFAULT_MAX_HEADING_RAD",
    "DEFAULT_PARETO_FRACTIONS", "DEFAULT_RECOMMENDATION", "DEFAULT_TIP_GAINS", "DEFAULT_VALIDATION_DURATION_S",
    "DesignCheck", "DesignProblem", "DesignResult", "JointTrajectory", "LAST_LINK_SHELL_M", "LENGTH_UNIT_M",
    "LINE_RETRIES", "LINE_TOLERANCE", "MATCH_S_SUM_M2", "MIN_AMPLITUDE_RAD", "OptimalDesign", "PlanarTail",
    "STUDY_LINK_COUNTS", "ServoLimits", "TailLoads", "VALIDATION_BODY_GAINS", "VALIDATION_TIP_GAINS",
    "VALIDATION_TOLERANCE", "Validation", "binding_constraints", "chain_s_sum", "check_drive", "check_trajectory",
    "command_phasor", "default_gains", "design_rows", "driven_s_sum", "driven_s_sum_gradient",
    "effort_harmonic_residual", "servo_response", "format_answer", "format_study", "from_record", "front_table",
    "harmonic_trajectory", "kinematic_optimum", "link_study", "links_paragraph", "lower_link_bounds",
    "optimize_design", "plot_front", "plot_study", "recommended_designs", "recommended_table", "servo_command",
    "shape_drive", "short_binding", "si_gains", "solve_count", "stored_study", "study_table", "study_virtual_mass",
    "to_record", "validate_design", "validate_study", "validation_gains", "validation_rows", "validation_scenario",
    "validation_table", "water_params", "wave_trajectory", "write_outputs"
]
