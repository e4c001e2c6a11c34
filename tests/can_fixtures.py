"""A bench in two vendors' DBC files, written here: an inverter with IEEE float and signed
signals, a multiplexed status message, two fault words and no housing temperature; a
dynamometer and transducer in a second DBC, in a profile part the lab profile includes.

Cycle times come from the DBCs (``GenMsgCycleTime``): no profile gives a period.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import yaml

#: the inverter vendor's DBC. INV_CMD.TorqueRef is an IEEE float declared unsigned (``@1+``):
#: the case that sent -10 N m as 0.0. INV_STAT is multiplexed by Page: page 1 the DC link,
#: page 2 the temperature and the two fault words.
INV_DBC = """VERSION ""

NS_ :

BS_:

BU_: INV HOST

BO_ 768 INV_CMD: 8 HOST
 SG_ TorqueRef : 0|32@1+ (1,0) [0|0] "Nm" INV
 SG_ Enable : 32|1@1+ (1,0) [0|1] "" INV
 SG_ Mode : 40|8@1+ (1,0) [0|3] "" INV

BO_ 769 INV_STAT: 8 INV
 SG_ Page M : 0|8@1+ (1,0) [0|0] "" HOST
 SG_ DcVoltage m1 : 8|16@1+ (0.1,0) [0|1000] "V" HOST
 SG_ DcCurrent m1 : 24|16@1- (0.01,0) [-300|300] "A" HOST
 SG_ WindingTemp m2 : 8|16@1- (0.1,0) [-40|250] "degC" HOST
 SG_ FaultWord1 m2 : 24|16@1+ (1,0) [0|65535] "" HOST
 SG_ FaultWord2 m2 : 40|16@1+ (1,0) [0|65535] "" HOST
 SG_ State : 56|8@1+ (1,0) [0|255] "" HOST

BA_DEF_ BO_ "GenMsgCycleTime" INT 0 65535;
BA_DEF_DEF_ "GenMsgCycleTime" 0;
BA_ "GenMsgCycleTime" BO_ 768 5;
BA_ "GenMsgCycleTime" BO_ 769 10;
SIG_VALTYPE_ 768 TorqueRef : 1;
"""

#: the dynamometer's and transducer's DBC. DYN_CMD.SpeedRef an unsigned-declared float, the
#: feed-forward signed 16 bit; DYN_XDCR the shaft speed a float, the torque signed 32 bit.
DYNO_DBC = """VERSION ""

NS_ :

BS_:

BU_: DYNO XDCR HOST

BO_ 1024 DYN_CMD: 8 HOST
 SG_ SpeedRef : 0|32@1+ (1,0) [0|0] "rpm" DYNO
 SG_ TorqueFF : 32|16@1- (0.01,0) [-300|300] "Nm" DYNO
 SG_ DynEnable : 48|1@1+ (1,0) [0|1] "" DYNO

BO_ 1025 DYN_XDCR: 8 XDCR
 SG_ Speed : 0|32@1+ (1,0) [0|0] "rpm" HOST
 SG_ Torque : 32|32@1- (0.001,0) [-500|500] "Nm" HOST

BA_DEF_ BO_ "GenMsgCycleTime" INT 0 65535;
BA_DEF_DEF_ "GenMsgCycleTime" 0;
BA_ "GenMsgCycleTime" BO_ 1024 5;
BA_ "GenMsgCycleTime" BO_ 1025 5;
SIG_VALTYPE_ 1024 SpeedRef : 1;
SIG_VALTYPE_ 1025 Speed : 1;
"""

#: the profile part of the dynamometer and transducer (included by the lab's profile)
DYNO_PART: dict[str, Any] = {
    "description": "dynamometer VendorD and transducer, for inclusion",
    "dbc": "dyno.dbc",
    "commands": {
        "speed_rpm": {"message": "DYN_CMD", "signal": "SpeedRef", "unit": "rpm"},
        "dyno_torque_ff_nm": {"message": "DYN_CMD", "signal": "TorqueFF", "unit": "Nm"},
        "enable": [{"message": "DYN_CMD", "signal": "DynEnable"}],
    },
    "measurements": {
        "speed_rpm": {"message": "DYN_XDCR", "signal": "Speed", "unit": "rpm"},
        "torque_nm": {"message": "DYN_XDCR", "signal": "Torque", "unit": "Nm"},
    },
    "transmit": {"DYN_CMD": {}},
    "receive": {"DYN_XDCR": {"timeout_s": 0.25}},
}

#: the lab's profile: the inverter, with the dynamometer part included
LAB: dict[str, Any] = {
    "name": "lab-float-mux",
    "dbc": "inv.dbc",
    "include": "dyno.yaml",
    "ratings": {
        "max_torque_nm": 52.0,
        "max_speed_rpm": 2000.0,
        "max_power_w": 11000.0,
        "max_winding_temp_c": 155.0,
        "max_housing_temp_c": 100.0,
    },
    "commands": {
        "drive_torque_nm": {"message": "INV_CMD", "signal": "TorqueRef", "unit": "Nm"},
        "enable": [{"message": "INV_CMD", "signal": "Enable"}],
    },
    "measurements": {
        "dc_voltage_v": {"message": "INV_STAT", "signal": "DcVoltage", "unit": "V", "mux": 1},
        "dc_current_a": {"message": "INV_STAT", "signal": "DcCurrent", "unit": "A", "mux": 1},
        "winding_temp_c": {
            "message": "INV_STAT",
            "signal": "WindingTemp",
            "unit": "degC",
            "mux": 2,
        },
        "unavailable": ["housing_temp_c"],
        "drive_state": {"message": "INV_STAT", "signal": "State", "unit": ""},
        "fault_code": [
            {
                "message": "INV_STAT",
                "signal": "FaultWord1",
                "mux": 2,
                "bits": {0: "OverCurrent", 3: "DcLinkOverVoltage"},
            },
            {"message": "INV_STAT", "signal": "FaultWord2", "mux": 2, "bits": {15: "Watchdog"}},
        ],
    },
    "transmit": {"INV_CMD": {"constants": {"Mode": 1}, "safe": {"Mode": 0}}},
    "receive": {"INV_STAT": {"timeout_s": 0.25}},
    "emulator": {"command_timeout_s": 0.2, "tick_s": 0.002},
}


def write_lab(
    directory: Path,
    lab: dict[str, Any] | None = None,
    dyno: dict[str, Any] | None = None,
    inv_dbc: str = INV_DBC,
    dyno_dbc: str = DYNO_DBC,
) -> Path:
    """The two DBCs, the dynamometer part and the lab profile in ``directory``; the lab
    profile's path."""
    directory.mkdir(parents=True, exist_ok=True)
    (directory / "inv.dbc").write_text(inv_dbc)
    (directory / "dyno.dbc").write_text(dyno_dbc)
    (directory / "dyno.yaml").write_text(yaml.safe_dump(DYNO_PART if dyno is None else dyno))
    path = directory / "lab.yaml"
    path.write_text(yaml.safe_dump(LAB if lab is None else lab))
    return path
