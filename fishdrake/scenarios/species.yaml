# The three species of the thesis on the built tail (Table 4.1), tethered as on the rig.
# Fields left out take the schema's defaults (fishdrake/scenario.py), which carry units.
#
# Virtual mass m (hydro.virtual_mass_kg_m): FITTED, one value per species, so that the
# simulated mean load-cell thrust equals Table 5.1's measured mean (trevally 29.8 mN,
# butterfish 19.81 mN, boxfish 6.46 mN). Eq. (21) with the fin's 188.6 mm width gives
# 27.85 kg/m and thrusts about 100x the rig's; no single m fits all three species (see
# `fishdrake table`). The force model (issue 18): the fin's normal force is the reactive
# term alone (fin_normal_cd 0, its skin friction kept), the link shells' eq. (19) drag,
# thesis thrust form, dh/dt read on the material tip. Provenance: at the shipped defaults
# (the servo's trapezoidal scheme with the goal and its BDF2 rate at one instant, the step
# 5 ms shortened to a whole fraction of the period with at least 400 steps per period,
# load_velocity_extrapolation 0.5, link_normal_cd 1.2, derivative unit 1 ms, periodic path),
# calibration.fit_virtual_mass with tolerance 1e-4, measured 2026-12-17 at 49be6e7.
# Refit after changing any model setting, with one command:
#     python -m fishdrake.calibration   (rewrites the values and this line)
# Everything else a run reports (max/min, speed, tracking, the Lighthill term) is predicted.
trevally:
  species: trevally
  trajectory: harmonic
  hydro:
    virtual_mass_kg_m: 0.2335

butterfish:
  species: butterfish
  trajectory: harmonic
  hydro:
    virtual_mass_kg_m: 0.2823

boxfish:
  species: boxfish
  trajectory: harmonic
  hydro:
    virtual_mass_kg_m: 3.972

# The discretized body wave instead of Table 5.1's harmonic drive (m: the trevally's fit,
# made with the harmonic drive).
trevally_wave:
  species: trevally
  trajectory: wave
  discretization_base: follow
  hydro:
    virtual_mass_kg_m: 0.2335

# Free swimming: the tail's base is welded to a forebody on a free base joint in the plant,
# so the swim speed feeds back into the tail's flow and the whole swimmer (body and tail)
# moves under the water's loads on both, one evaluation per step. Sway and yaw (eq. 23-24)
# are swim.lateral_dynamics, off as in the thesis. Lighthill's large-amplitude thrust form:
# the thesis's eq. (20) carries U^2 (dh/dx)^2 with dh/dx = tan(gamma), which diverges as the
# fin turns toward 90 deg (the shipped drive reaches 73 deg, amplitude x1.3 passes 90 deg and
# drove the eq. (20) swimmer backwards at 3 m/s); m refitted with that form to Table 5.1's
# tethered mean (`fishdrake simulate` on this scenario shows the other model choices, each
# refitted).
# The forebody's yaw inertia is a whole fish body's, not Table 3.4's 5.08e-4 kg m^2 (about
# 30x below a 1.19 kg, 0.505 m body's): a slender ellipsoid m (L^2 + w^2)/20 with
# L = 0.505 m, w = 0.06 m gives 0.0154 kg m^2.
trevally_free:
  species: trevally
  coupling: free
  hydro:
    thrust_form: large_amplitude
    virtual_mass_kg_m: 0.1959
  swim:
    J_bz_kg_m2: 0.0154
  # 200 steps per period (6.67 ms at 0.75 Hz), not the tethered 400: the tethered floor
  # guards the load cell's small mean, while a free run's result is its mean speed, which
  # is within 0.2 % of the step → 0 limit here (0.3 % at amplitude ×1.3 and with sway and
  # yaw free; tests/test_free_swimming.py) at half the cost of 400.
  driver: !SimulatedTail
    time_step_s: 0.0066667
    min_steps_per_period: 200

# Defaults only (first principles: m from eq. 21).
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
