# drivebench-default: the frame layout of our own (profiles/drivebench_default.dbc).
# Little-endian (Intel) signals, 11-bit ids, physical units on the bus, no counters.
name: drivebench-default
description: >-
  Drive inverter (torque control), dynamometer drive (speed control with torque
  feed-forward) and torque/speed transducer, all in the layout drivebench defines.
dbc: drivebench_default.dbc
ratings:
  max_torque_nm: 52.0
  max_speed_rpm: 2000.0
  max_power_w: 11000.0
  max_winding_temp_c: 155.0
  max_housing_temp_c: 100.0
sample_period_s: 0.001

commands:
  drive_torque_nm: {message: DB_DRIVE_CMD, signal: TorqueCmd, unit: Nm}
  speed_rpm: {message: DB_DYNO_CMD, signal: SpeedCmd, unit: rpm}
  dyno_torque_ff_nm: {message: DB_DYNO_CMD, signal: TorqueFF, unit: Nm}
  enable:
    - {message: DB_DRIVE_CMD, signal: DriveEnable}
    - {message: DB_DYNO_CMD, signal: DynoEnable}

measurements:
  speed_rpm: {message: DB_XDCR, signal: ShaftSpeed, unit: rpm}
  torque_nm: {message: DB_XDCR, signal: ShaftTorque, unit: Nm}
  dc_voltage_v: {message: DB_DRIVE_STAT, signal: DcVoltage, unit: V}
  dc_current_a: {message: DB_DRIVE_STAT, signal: DcCurrent, unit: A}
  winding_temp_c: {message: DB_DRIVE_TEMP, signal: WindingTemp, unit: degC}
  housing_temp_c: {message: DB_DRIVE_TEMP, signal: HousingTemp, unit: degC}
  drive_state: {message: DB_DRIVE_STAT, signal: DriveState}
  fault_code: {message: DB_DRIVE_STAT, signal: FaultCode}
  # the dynamometer's speed regulator output mu_c2: P21 of 'full' decoupling acts on it
  dyno_regulator_nm: {message: DB_DYNO_STAT, signal: RegulatorTorque, unit: Nm}

transmit:
  DB_DRIVE_CMD:
    period_s: 0.005
    constants: {ControlMode: 1}       # 1 = torque control
    safe: {ControlMode: 0}            # off once stopped
  DB_DYNO_CMD:
    period_s: 0.005

receive:
  DB_XDCR: {period_s: 0.005, timeout_s: 0.040}
  DB_DYNO_STAT: {period_s: 0.002, timeout_s: 0.040}
  DB_DRIVE_STAT: {period_s: 0.020, timeout_s: 0.050}
  DB_DRIVE_TEMP: {period_s: 0.100, timeout_s: 0.300}

# P21 = (J_M s + B_M)/(J_DN s + B_D), eq. (12) of the paper: the decoupler's estimates of the
# test bed (Table 1: inertias 0.042 / 0.042 + 0.013 kg m^2, damping 0.003 / 0.005 N m s/rad)
decoupling: {j_m: 0.042, b_m: 0.003, j_dn: 0.055, b_d: 0.005}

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
