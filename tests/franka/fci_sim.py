"""One franka-sim FCI simulator (MuJoCo FR3) bound to one address, for the end-to-end tests.

Usage: fci_sim.py HOST PROBE_PORT

It serves the FCI on HOST:1337 with the real robot's communication and motion-limit checks
on (--enforce-comm-constraints --enforce-motion-limits), no gripper. Beside it, on
HOST:PROBE_PORT (TCP), it answers each line it is sent with one JSON line of the physics'
own joint state, {"q": [...7], "dq": [...7], "t": <monotonic s>}, read from the MuJoCo model,
never from the client: the tests judge the arm agent against it.

Needs FR3_MJCF (a local FR3 MJCF, e.g. franky-sim's assets) to run offline.
"""

import json
import socket
import sys
import threading
import time

from franka_sim import FrankaSimServer


def probe(server, host, port):
    listener = socket.create_server((host, port))
    while True:
        conn, _ = listener.accept()
        threading.Thread(target=answer, args=(server, conn), daemon=True).start()


def answer(server, conn):
    with conn, conn.makefile("rwb") as f:
        for _ in f:
            snap = server.physics_sim.get_robot_state() or {}
            line = {
                "q": [float(v) for v in snap.get("q", [])],
                "dq": [float(v) for v in snap.get("dq", [])],
                "t": time.monotonic(),
            }
            f.write((json.dumps(line) + "\n").encode())
            f.flush()


def main():
    host, probe_port = sys.argv[1], int(sys.argv[2])
    server = FrankaSimServer(
        host=host,
        enable_gripper=False,
        enforce_comm_constraints=True,
        enforce_motion_limits=True,
    )
    threading.Thread(target=probe, args=(server, host, probe_port), daemon=True).start()
    print(f"fci-sim on {host}:1337, probe on {host}:{probe_port}", flush=True)
    server.start()


if __name__ == "__main__":
    main()
