# coarse-dc (tests only): drivebench-default with a real drive's coarse DC measurements, as
# issue 10 found them: DC current in 0.1 A steps, DC voltage in 1 V steps (coarse_dc.dbc), the
# drive's status every 100 ms. Exercises resolution and rate aware measurement.
name: coarse-dc
description: >-
  drivebench-default with the DC current in 0.1 A steps, the DC voltage in 1 V steps and the
  drive status at 100 ms.
dbc: coarse_dc.dbc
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

transmit:
  DB_DRIVE_CMD:
    period_s: 0.005
    constants: {ControlMode: 1}       # 1 = torque control
    safe: {ControlMode: 0}            # off once stopped
  DB_DYNO_CMD:
    period_s: 0.005

receive:
  DB_XDCR: {period_s: 0.005, timeout_s: 0.040}
  DB_DRIVE_STAT: {period_s: 0.100, timeout_s: 0.300}
  DB_DRIVE_TEMP: {period_s: 0.100, timeout_s: 0.300}

safe_stop:
  torque_ramp_nm_per_s: 200.0
  speed_ramp_rpm_per_s: 2000.0

emulator:
  command_timeout_s: 0.1
  tick_s: 0.002                    # simulator steps of 2 ms between frame checks
