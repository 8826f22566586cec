"""Composes the 3D scene's transforms in a run.mcap (Foxglove's `/tf` channel,
foxglove.FrameTransforms) with Foxglove's own `mcap` reader, independently of the orchestrator:
at sampled cell poses (the `…/cell` channel, which carries each arm's joints), the world →
arm/<a>/flange transform as the /tf messages logged up to that time compose it.

Prints one JSON line per sample: {"t_ns", "arm", "q", "xyz_m", "quat_wxyz"}; exits 1 if a chain
cannot be composed (a frame missing on the way, or a loop).
"""
import json
import sys

import numpy as np
from mcap.reader import make_reader


def quat_mul(a, b):
    w1, x1, y1, z1 = a
    w2, x2, y2, z2 = b
    return np.array([
        w1 * w2 - x1 * x2 - y1 * y2 - z1 * z2,
        w1 * x2 + x1 * w2 + y1 * z2 - z1 * y2,
        w1 * y2 - x1 * z2 + y1 * w2 + z1 * x2,
        w1 * z2 + x1 * y2 - y1 * x2 + z1 * w2,
    ])


def rotate(q, v):
    p = quat_mul(quat_mul(q, np.array([0.0, *v])), q * np.array([1, -1, -1, -1]))
    return p[1:]


def compose(tree, child):
    """world -> child as (translation, quaternion w,x,y,z)."""
    t, q = np.zeros(3), np.array([1.0, 0.0, 0.0, 0.0])
    at, seen = child, set()
    while at != "world":
        if at in seen or at not in tree:
            return None
        seen.add(at)
        parent, lt, lq = tree[at]
        # T_parent<-at composed before what we have: T = L * T
        t = lt + rotate(lq, t)
        q = quat_mul(lq, q)
        at = parent
    return t, q / np.linalg.norm(q)


def main(path, samples):
    tfs, cells = [], []
    with open(path, "rb") as f:
        for schema, channel, message in make_reader(f).iter_messages(log_time_order=True):
            if channel.topic == "/tf":
                tfs.append((message.log_time, json.loads(message.data)["transforms"]))
            elif channel.topic.endswith("/cell"):
                cells.append((message.log_time, json.loads(message.data)))
    if not cells:
        print("no cell poses in the file", file=sys.stderr)
        return 1
    step = max(1, len(cells) // samples)
    tree, k = {}, 0
    for t_ns, cell in cells[::step]:
        # Every transform logged up to this cell pose's time.
        while k < len(tfs) and tfs[k][0] <= t_ns:
            for tr in tfs[k][1]:
                tl, r = tr["translation"], tr["rotation"]
                tree[tr["child_frame_id"]] = (
                    tr["parent_frame_id"],
                    np.array([tl["x"], tl["y"], tl["z"]]),
                    np.array([r["w"], r["x"], r["y"], r["z"]]),
                )
            k += 1
        for arm, pose in sorted(cell["arms"].items()):
            got = compose(tree, f"arm/{arm}/flange")
            if got is None:
                print(f"t={t_ns}: arm/{arm}/flange does not compose to world", file=sys.stderr)
                return 1
            print(json.dumps({"t_ns": t_ns, "arm": arm, "q": pose["q"],
                              "xyz_m": got[0].tolist(), "quat_wxyz": got[1].tolist()}))
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1], int(sys.argv[2]) if len(sys.argv) > 2 else 20))
