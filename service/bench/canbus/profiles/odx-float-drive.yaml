# odx-float-drive: a drive in the manner of the ODrive CAN protocol
# (profiles/odx_float_drive.dbc; node 3, ids = node << 5 | command, names invented): IEEE
# float signals in physical units, the drive's state requested by a message of its own
# (1 idle, 8 closed loop), and the DC bus and temperatures sent only when asked by a remote
# frame. The dynamometer and transducer are the lab's (the messages of drivebench_default.dbc).
name: odx-float-drive
description: >-
  ODrive-style drive: float torque command, axis state request and heartbeat, DC bus and
  temperatures polled by remote frame; dynamometer and transducer in the lab's layout.
dbc: odx_float_drive.dbc
ratings:
  max_torque_nm: 52.0
  max_speed_rpm: 2000.0
  max_power_w: 11000.0
  max_winding_temp_c: 155.0
  max_housing_temp_c: 100.0
sample_period_s: 0.001

commands:
  drive_torque_nm: {message: ODX_SET_INPUT_TORQUE, signal: InputTorque, unit: Nm}
  speed_rpm: {message: DB_DYNO_CMD, signal: SpeedCmd, unit: rpm}
  dyno_torque_ff_nm: {message: DB_DYNO_CMD, signal: TorqueFF, unit: Nm}
  enable:
    # the drive runs in closed-loop control (8) and idles (1) otherwise
    - {message: ODX_SET_AXIS_STATE, signal: AxisRequestedState, on_value: 8, off_value: 1}
    - {message: DB_DYNO_CMD, signal: DynoEnable}

measurements:
  speed_rpm: {message: DB_XDCR, signal: ShaftSpeed, unit: rpm}
  torque_nm: {message: DB_XDCR, signal: ShaftTorque, unit: Nm}
  dc_voltage_v: {message: ODX_GET_BUS_VI, signal: BusVoltage, unit: V}
  dc_current_a: {message: ODX_GET_BUS_VI, signal: BusCurrent, unit: A}
  # the ODrive has no winding sensor: its motor thermistor stands for the winding, the power
  # stage (FET) for the housing
  winding_temp_c: {message: ODX_GET_TEMPERATURE, signal: MotorTemperature, unit: degC}
  housing_temp_c: {message: ODX_GET_TEMPERATURE, signal: FetTemperature, unit: degC}
  drive_state: {message: ODX_HEARTBEAT, signal: AxisState}
  fault_code: {message: ODX_HEARTBEAT, signal: AxisError}

transmit:
  ODX_SET_INPUT_TORQUE: {period_s: 0.005}
  ODX_SET_AXIS_STATE: {period_s: 0.050}
  DB_DYNO_CMD: {period_s: 0.005}

receive:
  DB_XDCR: {period_s: 0.005, timeout_s: 0.040}
  ODX_HEARTBEAT: {period_s: 0.010, timeout_s: 0.050}
  # polled (protocol.polled): the period is the poll's, the timeout counts from the last answer
  ODX_GET_BUS_VI: {period_s: 0.010, timeout_s: 0.060}
  ODX_GET_TEMPERATURE: {period_s: 0.100, timeout_s: 0.300}

protocol:
  startup:
    - send_once: {ODX_CLEAR_ERRORS.Identify: 0}
    - wait: ODX_HEARTBEAT.AxisState
      equals: 1                        # IDLE
      timeout_s: 0.5
  enable:
    - wait: ODX_HEARTBEAT.AxisState
      equals: 8                        # CLOSED_LOOP_CONTROL
      timeout_s: 0.3
  shutdown:
    - wait: ODX_HEARTBEAT.AxisState
      equals: 1
      timeout_s: 0.5
  polled:
    ODX_GET_BUS_VI: {period_s: 0.010}          # a remote frame with the message's id
    ODX_GET_TEMPERATURE: {period_s: 0.100}
  emulated:
    # no enable lockout; the heartbeat's AxisState: idle unless running
    state: {signal: ODX_HEARTBEAT.AxisState, locked: 1, ready: 1, running: 8, fault: 1}
    fault_clear: {ODX_CLEAR_ERRORS.Identify: 0}

safe_stop:
  torque_ramp_nm_per_s: 200.0
  speed_ramp_rpm_per_s: 2000.0

emulator:
  command_timeout_s: 0.1
  tick_s: 0.002

# The sensors' declared error bounds (data sheet / calibration certificate, not actual errors):
# each point's u95 combines them with the signal resolution and the window's standard error
# (docs/results.md "Measurement uncertainty"). Units: the channel's; gain_error relative.
sensors:
  torque_nm: {offset: 0.02, gain_error: 0.0005, drift_per_h: 0.01}   # class-0.05 transducer, 100 N m
  speed_rpm: {gain_error: 0.0001}                                      # encoder, time base
  dc_voltage_v: {offset: 0.2, gain_error: 0.0005}                      # power analyser, DC channel
  dc_current_a: {offset: 0.02, gain_error: 0.001, drift_per_h: 0.01}
calibration_policy: refuse
