"""Conformance check of the TRANS-AM UR controller emulator with SDU Robotics' ur_rtde
(PyPI `ur-rtde`), a real third-party RTDE client.

Usage: python3 ur_rtde_check.py HOST
Prints one JSON object with what RTDEReceiveInterface read; exits non-zero on any failure.
"""

import json
import sys
import time

try:
    import rtde_receive
except ImportError as e:  # the Rust test turns this into a FAIL with the install command
    print(f"the ur_rtde Python module is missing ({e}): pip install ur-rtde", file=sys.stderr)
    sys.exit(3)

VARIABLES = [
    "timestamp",
    "actual_TCP_pose",
    "actual_q",
    "robot_mode",
    "safety_mode",
    "runtime_state",
    "safety_status_bits",
]


def main() -> int:
    host = sys.argv[1] if len(sys.argv) > 1 else "127.0.0.1"
    verbose = len(sys.argv) > 2 and sys.argv[2] == "-v"
    r = rtde_receive.RTDEReceiveInterface(host, -1.0, VARIABLES, verbose)
    time.sleep(0.2)
    t0 = r.getTimestamp()
    time.sleep(0.5)
    out = {
        "connected": r.isConnected(),
        "timestamp_start": t0,
        "timestamp": r.getTimestamp(),
        "actual_TCP_pose": list(r.getActualTCPPose()),
        "actual_q": list(r.getActualQ()),
        "robot_mode": r.getRobotMode(),
        "safety_mode": r.getSafetyMode(),
        "runtime_state": r.getRuntimeState(),
        "safety_status_bits": r.getSafetyStatusBits(),
        "protective_stopped": r.isProtectiveStopped(),
        "emergency_stopped": r.isEmergencyStopped(),
    }
    r.disconnect()
    print(json.dumps(out))
    problems = []
    if not out["connected"]:
        problems.append("not connected")
    if len(out["actual_TCP_pose"]) != 6 or len(out["actual_q"]) != 6:
        problems.append("pose or q is not 6 values")
    if not out["timestamp"] > out["timestamp_start"] + 0.3:
        problems.append("timestamp did not advance over 0.5 s")
    if out["robot_mode"] != 7 or out["safety_mode"] != 1:
        problems.append("robot not running normally")
    for p in problems:
        print(f"conformance problem: {p}", file=sys.stderr)
    return 1 if problems else 0


if __name__ == "__main__":
    sys.exit(main())
