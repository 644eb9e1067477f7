"""The vendor's own library (Basicmicro `basicmicro` 2.0.10) against our emulated Roboclaws.

Usage: basicmicro_peer.py PORT BAUD
Prints one JSON object with what each call returned; the Rust test
(drivers/tests/roboclaw_vendor.rs) checks it and the emulators' state.
"""

import json
import sys

from basicmicro import Basicmicro

port, baud = sys.argv[1], int(sys.argv[2])
out = {}
with Basicmicro(port, baud, timeout=0.05, retries=3) as rc:
    for a in (0x80, 0x81):
        out[f"version_{a:#04x}"] = list(rc.ReadVersion(a))
        out[f"battery_{a:#04x}"] = list(rc.ReadMainBatteryVoltage(a))
        out[f"status_{a:#04x}"] = list(rc.ReadError(a))
        out[f"timeout_{a:#04x}"] = rc.SetTimeout(a, 0.5)
    # The packet that 0x80's decoder used to misread: 81 20 80 10 24 E3.
    out["duty_0x81_m1"] = rc.DutyM1(0x81, -32752)
    out["duty_0x80_m1m2"] = rc.DutyM1M2(0x80, 1000, -1000)
    out["duty_0x81_m2"] = rc.DutyM2(0x81, 2000)
    out["enc_0x80_m1"] = list(rc.ReadEncM1(0x80))
    out["enc_0x81_m1"] = list(rc.ReadEncM1(0x81))
print(json.dumps(out))
