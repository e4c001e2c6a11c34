# Motoring efficiency map of the paper's bench (Table 1: 52 N m, 2000 rpm, 11 kW).
# 10 speeds x 10 torques. The grid is clipped to the envelope |T * omega| <= max_power_w; with
# the default ratings (11 kW) every point fits (the corner, 50 N m at 2000 rpm, is 10.47 kW), on
# a bench with lower ratings the points beyond them are left out and listed by the preview.
name: efficiency_map
version: 1
description: >
  Motoring efficiency map, 200..2000 rpm step 200, 5..50 N m step 5, low torque first within
  each speed, clipped to the bench envelope (11 kW). Reference point 1000 rpm / 25 N m every
  25 points exposes drift; cooldown above 130 C winding.
steps:
  - type: set_decoupling
    mode: p12
  - type: efficiency_map
    speeds_rpm: {start: 200, stop: 2000, step: 200}
    torques_nm: {start: 5, stop: 50, step: 5}
    quadrants: [motoring]
    order: low_torque_first
    speed_ramp_rpm_per_s: 500
    torque_ramp_nm_per_s: 50
    cooldown: {channel: winding_temp_c, above_c: 130, below_c: 100, max_s: 3600}
    reference: {speed_rpm: 1000, torque_nm: 25, every_n_points: 25}
    # 4 s: at 200 rpm / 5 N m (0.37 A) the noise of the mean DC current (10 mA per sample) alone
    # gives the efficiency a standard deviation of 0.064 percentage points over 1 s, 0.032 over 4 s
    # (benchmarks/steady_state.py, docs/benchmarks.md)
    measure: {window_s: 4}
