# The paper's Figure 5 (and the experiment of Figure 7): speed response of the speed-controlled
# dynamometer to a step of the drive motor's torque, at constant speed, without decoupling, with
# the one-way P12 decoupler (eq. 11: P12 = -1) and with the full decoupler (eq. 12). Metrics of
# each capture: peak-to-peak speed deviation and regulation time back into +-2 rpm (the paper
# measured 211 -> 32 rpm and 415 -> 13 ms with P12 on its bench).
name: step_torque
version: 1
description: >
  Torque step 0 -> 30 N m and back at 1000 rpm, for decoupling none, p12 and full (the paper's
  Fig. 5 / Fig. 7): speed deviation peak-to-peak and regulation time into +-2 rpm.
steps:
  - type: set_decoupling
    mode: none
  - {type: step_response, kind: torque, speed_rpm: 1000, torque_from_nm: 0, torque_to_nm: 30,
     pre_s: 0.2, capture_s: 1.5, band_rpm: 2.0}
  - {type: step_response, kind: torque, speed_rpm: 1000, torque_from_nm: 30, torque_to_nm: 0,
     pre_s: 0.2, capture_s: 1.5, band_rpm: 2.0}
  - type: set_decoupling
    mode: p12
  - {type: step_response, kind: torque, speed_rpm: 1000, torque_from_nm: 0, torque_to_nm: 30,
     pre_s: 0.2, capture_s: 1.5, band_rpm: 2.0}
  - {type: step_response, kind: torque, speed_rpm: 1000, torque_from_nm: 30, torque_to_nm: 0,
     pre_s: 0.2, capture_s: 1.5, band_rpm: 2.0}
  - type: set_decoupling
    mode: full
  - {type: step_response, kind: torque, speed_rpm: 1000, torque_from_nm: 0, torque_to_nm: 30,
     pre_s: 0.2, capture_s: 1.5, band_rpm: 2.0}
  - {type: step_response, kind: torque, speed_rpm: 1000, torque_from_nm: 30, torque_to_nm: 0,
     pre_s: 0.2, capture_s: 1.5, band_rpm: 2.0}
