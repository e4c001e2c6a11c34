# Identification and self-tuned P21 (issue 11; docs/identification.md): the torque steps of
# step_torque with full decoupling on the decoupler's estimates as they are ("before"), then an
# identify step (J_M, J_DN, B_M, B_D, friction, shaft stiffness), tune_decoupler (P21 of eq. 12
# from the identified values) and the same steps again ("after"). Each step's metrics carry the
# shaft-torque peak-to-peak (shaft_torque_p2p_nm) and the speed deviation.
name: identify_and_tune
version: 1
description: >
  Full-decoupling torque steps 0 -> 30 -> 0 N m at 1000 rpm before and after identifying the
  bench's mechanics and tuning P21 from them: shaft-torque and speed peak-to-peak.
steps:
  - type: set_decoupling
    mode: full
  - {type: step_response, label: "before: torque step 0 -> 30 N m", kind: torque,
     speed_rpm: 1000, torque_from_nm: 0, torque_to_nm: 30, pre_s: 0.2, capture_s: 1.5,
     band_rpm: 2.0}
  - {type: step_response, label: "before: torque step 30 -> 0 N m", kind: torque,
     speed_rpm: 1000, torque_from_nm: 30, torque_to_nm: 0, pre_s: 0.2, capture_s: 1.5,
     band_rpm: 2.0}
  - type: identify
  - type: tune_decoupler
  - type: set_decoupling
    mode: full
  - {type: step_response, label: "after: torque step 0 -> 30 N m", kind: torque,
     speed_rpm: 1000, torque_from_nm: 0, torque_to_nm: 30, pre_s: 0.2, capture_s: 1.5,
     band_rpm: 2.0}
  - {type: step_response, label: "after: torque step 30 -> 0 N m", kind: torque,
     speed_rpm: 1000, torque_from_nm: 30, torque_to_nm: 0, pre_s: 0.2, capture_s: 1.5,
     band_rpm: 2.0}
