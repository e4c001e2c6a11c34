# Temperature rise at 1500 rpm and 25 N m (3.9 kW) until thermal equilibrium of the winding,
# by the IEC 60034-1 criterion: the gradient from straight-line fits over two successive
# 15-minute intervals is at most 2 K per hour in both. Then the hot point is measured.
name: temperature_rise
version: 1
description: >
  Temperature rise at 1500 rpm, 25 N m until thermal equilibrium of the winding (IEC 60034-1:
  at most 2 K/h over two successive 900 s intervals), then a measurement of the hot point.
steps:
  - type: set_decoupling
    mode: p12
  - type: set_point
    label: temperature rise 1500 rpm 25 N m
    speed_rpm: 1500
    speed_ramp_rpm_per_s: 500
    torque_nm: 25
    torque_ramp_nm_per_s: 50
  - type: wait_steady
  - type: thermal_hold
    channel: winding_temp_c
    interval_s: 900
    max_gradient_k_per_h: 2.0
    min_s: 1800
    max_s: 21600
    on_timeout: fail
    # for the preview only: on the simulated bench (housing time constant c_h * r_ha = 40 min)
    # the 2 K/h rule holds in both intervals after roughly 2.5 h
    estimate_s: 9000
  - type: measure
    window_s: 2.0
