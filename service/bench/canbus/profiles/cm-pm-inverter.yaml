# cm-pm-inverter: an inverter in the manner of Cascadia Motion / RMS PM controllers
# (profiles/cm_pm_inverter.dbc; ids and names invented): the torque command is a magnitude
# with a separate direction bit, the inverter refuses to enable until it has seen enable = 0
# for a while (the "enable lockout"), reports its vehicle state machine (VSM) and four 16-bit
# fault words, and clears its faults by a parameter write. The dynamometer and transducer are
# the lab's (the messages of drivebench_default.dbc). The device protocol is all in
# `protocol:`; no code knows this inverter.
name: cm-pm-inverter
description: >-
  PM-style inverter (torque magnitude + direction bit, enable lockout, VSM state, fault words,
  fault clear by parameter write), dynamometer and transducer in the lab's layout.
dbc: cm_pm_inverter.dbc
ratings:
  max_torque_nm: 52.0
  max_speed_rpm: 2000.0
  max_power_w: 11000.0
  max_winding_temp_c: 155.0
  max_housing_temp_c: 100.0
sample_period_s: 0.001

commands:
  drive_torque_nm: {message: PMA_COMMAND, signal: TorqueCmd, unit: Nm}
  speed_rpm: {message: DB_DYNO_CMD, signal: SpeedCmd, unit: rpm}
  dyno_torque_ff_nm: {message: DB_DYNO_CMD, signal: TorqueFF, unit: Nm}
  enable:
    - {message: PMA_COMMAND, signal: InverterEnable}
    - {message: DB_DYNO_CMD, signal: DynoEnable}

measurements:
  speed_rpm: {message: DB_XDCR, signal: ShaftSpeed, unit: rpm}
  torque_nm: {message: DB_XDCR, signal: ShaftTorque, unit: Nm}
  dc_voltage_v: {message: PMA_VOLTAGE, signal: DcBusVoltage, unit: V}
  dc_current_a: {message: PMA_CURRENT, signal: DcBusCurrent, unit: A}
  winding_temp_c: {message: PMA_TEMP_3, signal: StatorTemp, unit: degC}
  housing_temp_c: {message: PMA_TEMP_3, signal: HousingTemp, unit: degC}
  drive_state: {message: PMA_INTERNAL_STATES, signal: VsmState}
  # the four 16-bit fault words, one bit per fault (names in the manner of the PM family's)
  fault_code:
    - {message: PMA_FAULT_CODES, signal: PostFaultLo, bits: {0: HwGateDesaturation, 1: HwOverCurrent, 5: DcBusVoltageHigh, 6: DcBusVoltageLow}}
    - {message: PMA_FAULT_CODES, signal: PostFaultHi, bits: {0: BrakeShortCircuit, 6: EepromChecksumInvalid}}
    - {message: PMA_FAULT_CODES, signal: RunFaultLo, bits: {0: MotorOverSpeed, 1: OverCurrent, 2: OverVoltage, 3: InverterOverTemperature, 5: UnderVoltage}}
    - {message: PMA_FAULT_CODES, signal: RunFaultHi, bits: {0: CanCommandMessageLost, 1: MotorOverTemperature}}

transmit:
  PMA_COMMAND:
    period_s: 0.005
    # torque mode, no discharge, the inverter's own torque limit
    constants: {SpeedCmd: 0, InverterDischarge: 0, SpeedModeEnable: 0, TorqueLimit: 0}
  DB_DYNO_CMD:
    period_s: 0.005

receive:
  DB_XDCR: {period_s: 0.005, timeout_s: 0.040}
  PMA_CURRENT: {period_s: 0.010, timeout_s: 0.050}
  PMA_VOLTAGE: {period_s: 0.010, timeout_s: 0.050}
  PMA_INTERNAL_STATES: {period_s: 0.010, timeout_s: 0.050}
  PMA_FAULT_CODES: {period_s: 0.100, timeout_s: 0.300}
  PMA_TEMP_3: {period_s: 0.100, timeout_s: 0.300}

protocol:
  startup:
    # clear the faults: parameter 20 written with 0
    - send_once: {PMA_PARAM_CMD.ParamAddress: 20, PMA_PARAM_CMD.ParamWrite: 1, PMA_PARAM_CMD.ParamData: 0}
    # the enable lockout: enable = 0 for 0.5 s (and a margin)
    - hold: {PMA_COMMAND.InverterEnable: 0}
      for_s: 0.6
    - wait: PMA_INTERNAL_STATES.InverterEnableLockout
      equals: 0
      timeout_s: 0.2
    - wait: PMA_INTERNAL_STATES.VsmState
      equals: 5                        # VSM_READY
      timeout_s: 0.5
  enable:
    - wait: PMA_INTERNAL_STATES.InverterEnableLockout
      equals: 0
      timeout_s: 0.1
    - wait: PMA_INTERNAL_STATES.VsmState
      equals: 6                        # MOTOR_RUNNING
      timeout_s: 0.3
  shutdown:
    - wait: PMA_INTERNAL_STATES.VsmState
      equals: 5                        # back to VSM_READY once disabled
      timeout_s: 0.5
  direction:
    commands:
      # the torque command is a magnitude; its sign is DirectionCmd (1 forward, 0 reverse)
      drive_torque_nm: {signal: DirectionCmd, positive: 1, negative: 0}
  emulated:
    enable_lockout_s: 0.5
    state: {signal: PMA_INTERNAL_STATES.VsmState, locked: 4, ready: 5, running: 6, fault: 7}
    lockout: PMA_INTERNAL_STATES.InverterEnableLockout
    fault_clear: {PMA_PARAM_CMD.ParamAddress: 20, PMA_PARAM_CMD.ParamWrite: 1, PMA_PARAM_CMD.ParamData: 0}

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
