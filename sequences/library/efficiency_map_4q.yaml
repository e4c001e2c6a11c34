# Motoring and generating efficiency map at forward speed (torque-speed quadrants I and IV):
# generating points have negative drive torque at positive speed, the dynamometer drives and the
# drive motor brakes (efficiency = P_elec / P_mech). Add `reverse` to `directions` for
# quadrants II and III (negative speed).
name: efficiency_map_4q
version: 1
description: >
  Motoring and generating efficiency map, 200..2000 rpm step 200, 5..50 N m step 5 in both
  quadrants, low torque first within each speed (motoring, then generating), clipped to the
  bench envelope. Reference point 1000 rpm / 25 N m motoring every 40 points.
steps:
  - type: set_decoupling
    mode: p12
  - type: efficiency_map
    speeds_rpm: {start: 200, stop: 2000, step: 200}
    torques_nm: {start: 5, stop: 50, step: 5}
    quadrants: [motoring, generating]
    directions: [forward]
    order: low_torque_first
    speed_ramp_rpm_per_s: 500
    torque_ramp_nm_per_s: 50
    cooldown: {channel: winding_temp_c, above_c: 130, below_c: 100, max_s: 3600}
    reference: {speed_rpm: 1000, torque_nm: 25, every_n_points: 40}
    # 4 s, as in efficiency_map.yaml: the noise of the mean DC current dominates the efficiency's
    # error at low power (0.032 percentage points standard deviation at 200 rpm / 5 N m)
    measure: {window_s: 4}
