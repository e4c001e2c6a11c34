# co402-drive: a CANopen CiA 402 drive with fixed PDO mapping (profiles/co402_drive.dbc,
# node 5): started by NMT, its state machine driven by the controlword (6 shutdown, 15 enable
# operation, 128 fault reset) and read from the statusword bits, torque in per mille of the
# rated torque (40 N m), and NO DC current measurement: p_elec and the efficiency need a
# power analyser on the DC link, or stay unknown.
name: co402-drive
description: >-
  CiA 402 drive (NMT start, controlword/statusword, torque in per mille of 40 N m rated), no DC
  current measurement; dynamometer and transducer in the lab's layout.
dbc: co402_drive.dbc
ratings:
  max_torque_nm: 52.0
  max_speed_rpm: 2000.0
  max_power_w: 11000.0
  max_winding_temp_c: 155.0
  max_housing_temp_c: 100.0
sample_period_s: 0.001

commands:
  # torque_nm = permille * 40 N m / 1000
  drive_torque_nm: {message: DRV_RPDO1, signal: TargetTorque, scale: 0.04, unit: permille}
  speed_rpm: {message: DB_DYNO_CMD, signal: SpeedCmd, unit: rpm}
  dyno_torque_ff_nm: {message: DB_DYNO_CMD, signal: TorqueFF, unit: Nm}
  enable:
    - {message: DRV_RPDO1, signal: Controlword, on_value: 15, off_value: 6}
    - {message: DB_DYNO_CMD, signal: DynoEnable}

measurements:
  speed_rpm: {message: DB_XDCR, signal: ShaftSpeed, unit: rpm}
  torque_nm: {message: DB_XDCR, signal: ShaftTorque, unit: Nm}
  dc_voltage_v: {message: DRV_TPDO2, signal: DcLinkVoltage, unit: V}
  unavailable: [dc_current_a]   # the drive does not measure it (see the head of this file)
  winding_temp_c: {message: DRV_TPDO3, signal: MotorTemp, unit: degC}
  housing_temp_c: {message: DRV_TPDO3, signal: DriveTemp, unit: degC}
  fault_code: {message: DRV_TPDO3, signal: ErrorCode}

transmit:
  DRV_RPDO1:
    period_s: 0.005
    constants: {ModesOfOperation: 10}   # cyclic synchronous torque
  DB_DYNO_CMD:
    period_s: 0.005

receive:
  DB_XDCR: {period_s: 0.005, timeout_s: 0.040}
  DRV_TPDO1: {period_s: 0.010, timeout_s: 0.050}
  DRV_TPDO2: {period_s: 0.010, timeout_s: 0.050}
  DRV_TPDO3: {period_s: 0.100, timeout_s: 0.300}

protocol:
  startup:
    - send_once: {NMT.NmtCommand: 1, NMT.NmtNode: 5}     # start remote node
    - hold: {DRV_RPDO1.Controlword: 128}                 # fault reset (a rising edge of bit 7)
      for_s: 0.05
    - hold: {DRV_RPDO1.Controlword: 6}                   # shutdown: ready to switch on
      for_s: 0.05
    - wait: DRV_TPDO1.SwFault
      equals: 0
      timeout_s: 0.2
  enable:
    - wait: DRV_TPDO1.SwOperationEnabled
      equals: 1
      timeout_s: 0.3
  shutdown:
    - wait: DRV_TPDO1.SwOperationEnabled
      equals: 0
      timeout_s: 0.5
  emulated:
    state: {signal: DRV_TPDO1.SwOperationEnabled, locked: 0, ready: 0, running: 1, fault: 0}

safe_stop:
  torque_ramp_nm_per_s: 200.0
  speed_ramp_rpm_per_s: 2000.0

emulator:
  command_timeout_s: 0.1
  tick_s: 0.002

# The sensors' declared error bounds (data sheet / calibration certificate, not actual errors):
# each point's u95 combines them with the signal resolution and the window's standard error
# (docs/results.md "Measurement uncertainty"). The drive measures no DC current: no sensor.
sensors:
  torque_nm: {offset: 0.02, gain_error: 0.0005, drift_per_h: 0.01}   # class-0.05 transducer, 100 N m
  speed_rpm: {gain_error: 0.0001}                                      # encoder, time base
  dc_voltage_v: {accuracy_class_pct: 0.5, full_scale: 800.0}          # the drive's own DC-link reading
calibration_policy: refuse
