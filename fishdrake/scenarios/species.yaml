# The three species of the thesis on the built tail (Table 4.1), tethered as on the rig.
# Fields left out take the schema's defaults (fishdrake/scenario.py), which carry units.
trevally:
  species: trevally
  trajectory: harmonic

butterfish:
  species: butterfish
  trajectory: harmonic

boxfish:
  species: boxfish
  trajectory: harmonic

# The discretized body wave instead of Table 5.1's harmonic drive.
trevally_wave:
  species: trevally
  trajectory: wave
  discretization_base: follow

# Free swimming: the swim speed feeds back into the thrust's U-terms and the links' flow.
trevally_free:
  species: trevally
  coupling: free
  hydro:
    thrust_form: full_w

# Defaults only.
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
