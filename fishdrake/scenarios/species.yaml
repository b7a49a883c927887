# The three species of the thesis on the built tail (Table 4.1), tethered as on the rig.
# Fields left out take the schema's defaults (fishdrake/scenario.py), which carry units.
#
# Virtual mass m: not set here, so every scenario takes m = C_m·πρb²/4 (eq. 21, b the fin's
# width) with ONE added-mass coefficient C_m for every species (hydro.calibration: joint),
# fitted on the three species' Table 5.1 mean thrusts together (fishdrake/scenarios/
# calibration.yaml, `python -m fishdrake.calibration` refits it). No single C_m fits all
# three; each species' residual is printed with its run, and every predicted figure carries
# the band the calibration and the model choices span (fishdrake.prediction_band).
# hydro.calibration: per_species fits each species alone (its mean then reproduced by
# construction: "fitted per species", not a prediction); eq21 takes C_m = hydro.beta.
# The force model: the fin's normal force is the reactive term alone (fin_normal_cd 0, its
# skin friction kept), as a vector (thrust and lateral force, hydro.lateral_reactive_force),
# the link shells' eq. (19) drag (C_D 1.2), thesis thrust form, dh/dt read on the material tip.
trevally:
  species: trevally
  trajectory: harmonic

butterfish:
  species: butterfish
  trajectory: harmonic

boxfish:
  species: boxfish
  trajectory: harmonic

# The discretized body wave instead of Table 5.1's harmonic drive (m: the joint fit, made
# with the harmonic drives).
trevally_wave:
  species: trevally
  trajectory: wave
  discretization_base: follow

# Free swimming: the tail's base is welded to a forebody on a free base joint in the plant,
# so the swim speed feeds back into the tail's flow and the whole swimmer (body and tail)
# moves under the water's loads on both, one evaluation per step. Sway and yaw (eq. 23-24)
# are swim.lateral_dynamics, off as in the thesis. Lighthill's large-amplitude thrust form:
# the thesis's eq. (20) carries U^2 (dh/dx)^2 with dh/dx = tan(gamma), which diverges as the
# fin turns toward 90 deg (the shipped drive reaches 73 deg, amplitude x1.3 passes 90 deg and
# drove the eq. (20) swimmer backwards at 3 m/s); m: the joint fit of that form
# (calibration.yaml), and `fishdrake simulate` prints the band of the other choices.
# The forebody's yaw inertia is a whole fish body's, not Table 3.4's 5.08e-4 kg m^2 (about
# 30x below a 1.19 kg, 0.505 m body's): a slender ellipsoid m (L^2 + w^2)/20 with
# L = 0.505 m, w = 0.06 m gives 0.0154 kg m^2.
trevally_free:
  species: trevally
  coupling: free
  hydro:
    thrust_form: large_amplitude
  swim:
    J_bz_kg_m2: 0.0154
  # 200 steps per period (6.67 ms at 0.75 Hz), not the tethered 400: the tethered floor
  # guards the load cell's small mean, while a free run's result is its mean speed, which
  # is within 0.2 % of the step → 0 limit here (0.3 % at amplitude ×1.3 and with sway and
  # yaw free; tests/test_free_swimming.py) at half the cost of 400.
  driver: !SimulatedTail
    time_step_s: 0.0066667
    min_steps_per_period: 200

# Defaults only (m: the joint fit of the default model).
defaults: {}

# One of everything that is not a default.
everything:
  species: butterfish
  trajectory: wave
  discretization_base: pinned
  amplitude_scale: 0.9
  frequency_hz: 0.6
  duration_s: 30.0
  ramp_s: 0.5
  coupling: free
  thrust_source: lighthill
  log_period_s: 0.01
  driver: !SimulatedTail
    time_step_s: 0.0005
  tail:
    link_height_m: 0.045
    fin_chord_m: 0.04
  servo:
    controller: pid
    pid_kp: [20.0, 20.0, 60.0]
    pid_ki: [0.0, 0.0, 0.0]
    pid_kd: [0.05, 0.05, 0.05]
  hydro:
    thrust_form: full_w
    virtual_mass_kg_m: 2.0
    beta: 0.9
    link_normal_cd: 1.1
  swim:
    body_mass_kg: 2.0
    initial_speed_m_s: 0.05
