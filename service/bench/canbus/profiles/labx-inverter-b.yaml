# labx-inverter-b: a lab's bench with a layout drivebench does not define
# (profiles/labx_inverter_b.dbc): 29-bit and 11-bit ids, big-endian (Motorola) signals,
# integer scalings with offsets, rolling counters, and the drive commanded in q-axis
# current through its torque constant instead of in torque. Only this file differs from
# drivebench-default; no code changes.
name: labx-inverter-b
description: >-
  Inverter B commanded in q-axis current (torque constant 0.13 N m/A), dynamometer with
  speed reference and torque feed-forward, transducer reporting angular velocity in rad/s.
dbc: labx_inverter_b.dbc
ratings:
  max_torque_nm: 52.0
  max_speed_rpm: 2000.0
  max_power_w: 11000.0
  max_winding_temp_c: 155.0
  max_housing_temp_c: 100.0
sample_period_s: 0.001

commands:
  # torque_nm = iq_a * 0.13 N m/A  (torque constant k_t)
  drive_torque_nm: {message: INVB_CTRL, signal: IqRef, scale: 0.13, unit: A}
  speed_rpm: {message: DYNO_REF, signal: SpeedRef, unit: rpm}
  dyno_torque_ff_nm: {message: DYNO_REF, signal: TorqueFfwd, unit: Nm}
  enable:
    - {message: INVB_CTRL, signal: RunReq}
    - {message: DYNO_REF, signal: DynoRun}

measurements:
  # speed_rpm = omega_rad_s * 60 / (2 pi)
  speed_rpm: {message: TQS_DATA, signal: Omega, scale: 9.549296585513721, unit: rad/s}
  torque_nm: {message: TQS_DATA, signal: Torque, unit: Nm}
  dc_voltage_v: {message: INVB_STAT, signal: Udc, unit: V}
  dc_current_a: {message: INVB_STAT, signal: Idc, unit: A}
  winding_temp_c: {message: INVB_TEMP, signal: TStator, unit: C}
  housing_temp_c: {message: INVB_TEMP, signal: TCase, unit: C}
  drive_state: {message: INVB_STAT, signal: InvState}
  fault_code: {message: INVB_STAT, signal: InvFault}

transmit:
  INVB_CTRL:
    period_s: 0.005
    constants: {CtrlWord: 0x21}       # bit 0: current mode, bit 5: CAN setpoint source
    counter: AliveCtr
    safe: {CtrlWord: 0}
  DYNO_REF:
    period_s: 0.005
    counter: DynoCtr

receive:
  TQS_DATA: {period_s: 0.005, timeout_s: 0.040, counter: TqsCtr}
  INVB_STAT: {period_s: 0.020, timeout_s: 0.050, counter: StatCtr}
  INVB_TEMP: {period_s: 0.050, timeout_s: 0.150}

safe_stop:
  torque_ramp_nm_per_s: 200.0
  speed_ramp_rpm_per_s: 2000.0

emulator:
  command_timeout_s: 0.1
  tick_s: 0.002                    # simulator steps of 2 ms between frame checks

# The sensors' declared error bounds (data sheet / calibration certificate, not actual errors):
# each point's u95 combines them with the signal resolution and the window's standard error
# (docs/results.md "Measurement uncertainty"). Units: the channel's; gain_error relative.
sensors:
  torque_nm: {offset: 0.02, gain_error: 0.0005, drift_per_h: 0.01}   # class-0.05 transducer, 100 N m
  speed_rpm: {gain_error: 0.0001}                                      # encoder, time base
  dc_voltage_v: {offset: 0.2, gain_error: 0.0005}                      # power analyser, DC channel
  dc_current_a: {offset: 0.02, gain_error: 0.001, drift_per_h: 0.01}
calibration_policy: refuse
