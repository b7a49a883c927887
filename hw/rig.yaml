# The thesis rig (chapter 4): three XM430-W350-T on a U2D2, an HX711 on an Arduino Uno.
# Loaded by fishdrake.hardware.rig.load_rig (Drake yaml_load_typed into RigConfig).
# port, baud, joints and each joint's name, id, limits and gains are required.
# Confirm the starred items on the real tail (docs/hardware.md#to-confirm-on-the-rig).

port: /dev/ttyUSB0            # U2D2 serial device
baud: 57600                   # servo bus [bit/s]; XM430 factory default (*). NOT 28800:
                              # allowed {9600, 57600, 115200, 1000000, 2000000, 3000000, 4000000}
operating_mode: 3             # register 11: Position Control
control_period_s: 0.025       # one sync write + one sync read per period [s] (40 Hz; the
                              # 57600-baud cycle is ~19 ms on the wire, bench/bus.py)
return_delay_time_us: 0       # register 9 [µs]; factory 500 µs costs 1.5 ms per cycle
bus_watchdog_s: 0.2           # register 98: servos stop if the host is silent this long [s]
max_joint_speed_rad_s: 4.817  # XM430-W350 no-load speed at 12 V (46 rpm) [rad/s]
max_retries: 2                # extra attempts per transaction
error_budget_s: 0.5           # failing cycles tolerated this long, then torque off [s]
health_check_every: 10        # read one servo's torque, watchdog, Hardware Error Status every N cycles [1–1000]
servo_check_max_s: 1.0        # ... so each servo is read back at least this often [s] (N × 3 × period = 0.75 s)
supply_voltage_every: 10      # read Present Input Voltage (144) in every N-th cycle's read [1–1000] (docs/energy.md)
reply_timeout_s: 0.034        # wait for a status packet beyond its wire time [s] (SDK's 2×16 ms + 2 ms)
give_up_max_s: 3.0            # ceiling on giving up on a silent bus [s]; this file's bound is 1.57 s
shutdown_bits: 52             # register 63: errors that shut a servo down (factory: overheating, shock, overload)
pwm_limit: 885                # register 36 [0.113 %]: 885 = 100 % (factory)
current_limit: 1193           # register 38 [2.69 mA]: factory; position mode does not use it
realtime_tolerance_s: 1.0     # lateness behind the drive's clock allowed [s], > error_budget_s ...
realtime_action: stop         # ... past it: stop (end the run) or flag (finish, marked degraded)
link_lengths_m: [0.10752, 0.07756, 0.06746]   # Table 4.1 [m]
fin_width_m: 0.1886           # caudal fin width b, Table 4.1 [m]

joints:                       # base to tip; gains: thesis Table 3.3
  - name: joint1
    id: 1                     # Dynamixel ID (*)
    lower_limit_rad: -1.0472  # −60° (*)
    upper_limit_rad: 1.0472   # +60° (*)
    p_gain: 800               # Position P Gain (84)
    i_gain: 0                 # Position I Gain (82)
    d_gain: 0                 # Position D Gain (80)
  - name: joint2
    id: 2
    lower_limit_rad: -1.0472
    upper_limit_rad: 1.0472
    p_gain: 800
    i_gain: 0
    d_gain: 0                 # printed as 0 in Table 3.3 (*)
  - name: joint3
    id: 3
    lower_limit_rad: -1.0472
    upper_limit_rad: 1.0472
    p_gain: 3000
    i_gain: 0
    d_gain: 250

load_cell:
  port: /dev/ttyACM0          # Arduino Uno (*); "" = run without a load cell
  baud: 57600                 # hx711_loadcell.ino Serial.begin rate [bit/s]
  offset_counts: 0.0          # tare [counts]; set by calibration
  counts_per_newton: 0.0      # [counts/N]; 0 = not calibrated (thrust logged as NaN)
  residual_n: .nan            # RMS calibration residual [N]
  calibration_masses_g: [4.0, 6.5]   # thesis §4.2
  thrust_sign: 1.0            # −1 if forward thrust lowers the reading
  stall_s: 1.0                # no new reading this long is a stall [s] (10 conversions at 10 SPS)
  stall_action: stop          # a stall or disconnect: stop (a fault) or flag (rows marked)
  max_jump_n: 1.0             # a reading this far from the last good one is rejected unless confirmed [N]; 0 = off
