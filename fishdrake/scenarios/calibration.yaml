# The added-mass coefficient C_m of the reactive force, m = C_m·πρb²/4 (thesis eq. 21,
# b the fin's width), fitted to Table 5.1's measured mean thrusts (trevally 29.8, butterfish
# 19.81, boxfish 6.46 mN) on the rig (tethered) by fishdrake.calibration:
#   joint:        one C_m for the three species together, minimising Σ ln²(T_i / M_i)
#                 (calibration.joint_loss): the default of every scenario (hydro.calibration);
#   per_species:  C_m fitted on each species alone ("fitted per species": that species'
#                 mean reproduced by construction); hydro.calibration: per_species;
#   joint_residual_percent: how far the joint fit's simulated mean misses each species'.
# No single C_m fits all three: the one-joint boxfish drive needs ~17x the whole-tail drives'
# (docs/model.md, "One force model"). One entry per model choice the prediction band varies
# (thrust form, dh/dt reading, link shells' normal C_D); the lateral reactive force on.
# Refit after changing any model setting, with one command (rewrites this file):
#     python -m fishdrake.calibration
# Provenance: measured 2026-12-22 at adeb815.
fits:
- model:
    thrust_form: thesis
    dh_dt_reading: material
    link_normal_cd: 1.2
  joint: 0.022599
  per_species:
    trevally: 0.0083785
    butterfish: 0.010131
    boxfish: 0.14269
  joint_residual_percent:
    trevally: 164.2
    butterfish: 134.1
    boxfish: -84.16
  joint_mean_thrust_mN:
    trevally: 78.731
    butterfish: 46.375
    boxfish: 1.023
- model:
    thrust_form: thesis
    dh_dt_reading: material
    link_normal_cd: 0.6
  joint: 0.022563
  per_species:
    trevally: 0.0084764
    butterfish: 0.0096395
    boxfish: 0.14268
  joint_residual_percent:
    trevally: 162.84
    butterfish: 139.07
    boxfish: -84.18
  joint_mean_thrust_mN:
    trevally: 78.326
    butterfish: 47.36
    boxfish: 1.022
- model:
    thrust_form: thesis
    dh_dt_reading: material
    link_normal_cd: 2.0
  joint: 0.022657
  per_species:
    trevally: 0.0083074
    butterfish: 0.010844
    boxfish: 0.14269
  joint_residual_percent:
    trevally: 165.46
    butterfish: 126.99
    boxfish: -84.12
  joint_mean_thrust_mN:
    trevally: 79.106
    butterfish: 44.966
    boxfish: 1.026
- model:
    thrust_form: thesis
    dh_dt_reading: eulerian
    link_normal_cd: 1.2
  joint: 0.01062
  per_species:
    trevally: 0.0038696
    butterfish: 0.0024918
    boxfish: 0.13418
  joint_residual_percent:
    trevally: 169.14
    butterfish: 360.44
    boxfish: -92.08
  joint_mean_thrust_mN:
    trevally: 80.204
    butterfish: 91.212
    boxfish: 0.511
- model:
    thrust_form: large_amplitude
    dh_dt_reading: material
    link_normal_cd: 1.2
  joint: 0.019661
  per_species:
    trevally: 0.0070296
    butterfish: 0.0081036
    boxfish: 0.14055
  joint_residual_percent:
    trevally: 173.91
    butterfish: 155.46
    boxfish: -86.01
  joint_mean_thrust_mN:
    trevally: 81.625
    butterfish: 50.607
    boxfish: 0.904
- model:
    thrust_form: large_amplitude
    dh_dt_reading: material
    link_normal_cd: 0.6
  joint: 0.019645
  per_species:
    trevally: 0.0071124
    butterfish: 0.0077108
    boxfish: 0.14055
  joint_residual_percent:
    trevally: 172.73
    butterfish: 160.6
    boxfish: -86.02
  joint_mean_thrust_mN:
    trevally: 81.272
    butterfish: 51.624
    boxfish: 0.903
- model:
    thrust_form: large_amplitude
    dh_dt_reading: material
    link_normal_cd: 2.0
  joint: 0.019689
  per_species:
    trevally: 0.0069694
    butterfish: 0.0086737
    boxfish: 0.14055
  joint_residual_percent:
    trevally: 174.89
    butterfish: 148.09
    boxfish: -85.99
  joint_mean_thrust_mN:
    trevally: 81.916
    butterfish: 49.146
    boxfish: 0.905
- model:
    thrust_form: large_amplitude
    dh_dt_reading: eulerian
    link_normal_cd: 1.2
  joint: 0.012152
  per_species:
    trevally: 0.0040558
    butterfish: 0.0035635
    boxfish: 0.13229
  joint_residual_percent:
    trevally: 193.44
    butterfish: 263.2
    boxfish: -90.81
  joint_mean_thrust_mN:
    trevally: 87.444
    butterfish: 71.95
    boxfish: 0.593
