# The paper's Figure 6: torque response of the torque-controlled drive motor (shaft torque at
# the transducer) to a step of the dynamometer's speed command, at constant drive torque,
# without decoupling, with P12 (eq. 11) and with the full decoupler (eq. 12). Metrics of each
# capture: peak-to-peak shaft-torque deviation and regulation time back into +-0.5 N m.
name: step_speed
version: 1
description: >
  Speed step 1000 -> 1200 rpm and back at 20 N m, for decoupling none, p12 and full (the
  paper's Fig. 6): shaft-torque deviation peak-to-peak and regulation time into +-0.5 N m.
steps:
  - type: set_decoupling
    mode: none
  - {type: step_response, kind: speed, torque_nm: 20, speed_from_rpm: 1000, speed_to_rpm: 1200,
     pre_s: 0.2, capture_s: 1.5, band_nm: 0.5}
  - {type: step_response, kind: speed, torque_nm: 20, speed_from_rpm: 1200, speed_to_rpm: 1000,
     pre_s: 0.2, capture_s: 1.5, band_nm: 0.5}
  - type: set_decoupling
    mode: p12
  - {type: step_response, kind: speed, torque_nm: 20, speed_from_rpm: 1000, speed_to_rpm: 1200,
     pre_s: 0.2, capture_s: 1.5, band_nm: 0.5}
  - {type: step_response, kind: speed, torque_nm: 20, speed_from_rpm: 1200, speed_to_rpm: 1000,
     pre_s: 0.2, capture_s: 1.5, band_nm: 0.5}
  - type: set_decoupling
    mode: full
  - {type: step_response, kind: speed, torque_nm: 20, speed_from_rpm: 1000, speed_to_rpm: 1200,
     pre_s: 0.2, capture_s: 1.5, band_nm: 0.5}
  - {type: step_response, kind: speed, torque_nm: 20, speed_from_rpm: 1200, speed_to_rpm: 1000,
     pre_s: 0.2, capture_s: 1.5, band_nm: 0.5}
