"""The official Feetech Python SDK (ftservo-python-sdk, module scservo_sdk) against a port.

An independent client: it knows nothing of this project's code. Used by the interop test
(tests/tests/hand_emulator.rs) and the bus-cycle bench (hand-agent/benches/bus_cycle.rs).

  feetech_sdk.py check PORT FIRST_ID   ping, model, sync-read, the HLS 7-byte write, and the
                                       step response of a 300-count step; prints one JSON line
  feetech_sdk.py bench PORT FIRST_ID SECONDS
                                       7-servo sync-read (6 bytes from 56) + sync-write (7 bytes
                                       from 41) cycles, as the control loop does; prints JSON
"""

import json
import sys
import time

import scservo_sdk as sdk

BAUD = 1_000_000
ADDR_TORQUE_ENABLE = 40
ADDR_ACC = 41
ADDR_PRESENT_POSITION = 56
ADDR_MODEL = 3


def fail(why):
    print(json.dumps({"ok": False, "error": why}))
    sys.exit(1)


def open_port(path):
    port = sdk.PortHandler(path)
    if not port.openPort():
        fail(f"cannot open {path}")
    if not port.setBaudRate(BAUD):
        fail(f"cannot set {BAUD} baud")
    return port, sdk.sms_sts(port)


def signed(v, bit=15):
    return -(v & ((1 << bit) - 1)) if v & (1 << bit) else v


def hls_block(position, torque, speed, acc=0):
    """The HLS "position with effort" block from address 41: acc, goal, torque, speed."""
    p = position & 0x7FFF if position >= 0 else (-position & 0x7FFF) | 0x8000
    return [acc, p & 0xFF, p >> 8, torque & 0xFF, torque >> 8, speed & 0xFF, speed >> 8]


def check(path, first):
    port, servo = open_port(path)
    ids = list(range(first, first + 7))
    out = {"ok": True}
    for i in ids:
        model, res, err = servo.ping(i)
        if res != sdk.COMM_SUCCESS:
            fail(f"ping {i}: {servo.getTxRxResult(res)}")
    out["model"] = model
    read = sdk.GroupSyncRead(servo, ADDR_PRESENT_POSITION, 6)
    for i in ids:
        read.addParam(i)
    res = read.txRxPacket()
    if res != sdk.COMM_SUCCESS:
        fail(f"sync-read: {servo.getTxRxResult(res)}")
    out["positions"] = [signed(read.getData(i, ADDR_PRESENT_POSITION, 2)) for i in ids]
    # Step the first servo by 300 counts from where it stands, as a new user would: goal to the
    # present position, torque on, then the 7-byte write.
    start, res, _ = servo.ReadPos(first)
    if res != sdk.COMM_SUCCESS:
        fail("read position")
    start = signed(start)
    servo.writeTxRx(first, ADDR_ACC, 7, hls_block(start, 1000, 0))
    servo.write1ByteTxRx(first, ADDR_TORQUE_ENABLE, 1)
    time.sleep(0.3)
    start, _, _ = servo.ReadPos(first)
    start = signed(start)
    goal = start + 300
    res, err = servo.writeTxRx(first, ADDR_ACC, 7, hls_block(goal, 1000, 0, acc=int(sys.argv[4]) if len(sys.argv) > 4 else 0))
    if res != sdk.COMM_SUCCESS:
        fail(f"7-byte write: {servo.getTxRxResult(res)}")
    peak, last = start, start
    t0 = time.monotonic()
    while time.monotonic() - t0 < 1.5:
        p, res, _ = servo.ReadPos(first)
        if res == sdk.COMM_SUCCESS:
            last = signed(p)
            peak = max(peak, last)
        time.sleep(0.002)
    out.update(
        start=start,
        goal=goal,
        peak=peak,
        final=last,
        overshoot_counts=peak - goal,
        overshoot_pct=100.0 * (peak - goal) / 300.0,
        final_error_counts=last - goal,
    )
    servo.write1ByteTxRx(first, ADDR_TORQUE_ENABLE, 0)
    port.closePort()
    print(json.dumps(out))


def bench(path, first, seconds):
    port, servo = open_port(path)
    ids = list(range(first, first + 7))
    read = sdk.GroupSyncRead(servo, ADDR_PRESENT_POSITION, 6)
    for i in ids:
        read.addParam(i)
    write = sdk.GroupSyncWrite(servo, ADDR_ACC, 7)
    for i in ids:
        write.addParam(i, hls_block(2048, 300, 1000))

    def cycle():
        if read.txRxPacket() != sdk.COMM_SUCCESS:
            fail("sync-read failed")
        for i in ids:
            if not read.isAvailable(i, ADDR_PRESENT_POSITION, 6):
                fail(f"servo {i} missing from the sync-read")
        if write.txPacket() != sdk.COMM_SUCCESS:
            fail("sync-write failed")

    for _ in range(200):
        cycle()
    n, t0 = 0, time.perf_counter()
    while time.perf_counter() - t0 < seconds:
        cycle()
        n += 1
    wall = time.perf_counter() - t0
    port.closePort()
    print(json.dumps({"ok": True, "cycles": n, "seconds": wall, "cycles_per_s": n / wall}))


if __name__ == "__main__":
    if len(sys.argv) >= 4 and sys.argv[1] == "check":
        check(sys.argv[2], int(sys.argv[3]))
    elif len(sys.argv) == 5 and sys.argv[1] == "bench":
        bench(sys.argv[2], int(sys.argv[3]), float(sys.argv[4]))
    else:
        print(__doc__, file=sys.stderr)
        sys.exit(2)
