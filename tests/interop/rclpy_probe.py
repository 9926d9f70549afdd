"""rclpy side of the interop test: a real ROS 2 (Kilted, Fast DDS) node that checks our nodes.

  graph    -- our three nodes and their topics are in the ROS graph with the right types
  values   -- images decode (rgb8, size, payload) and estimated states track true states
  command  -- actions published from rclpy are what our sim applies
  rosout   -- our nodes' warnings reach /rosout (rcl_interfaces/Log) under rcl's logger names
  diagnostics -- each node reports OK on /diagnostics; with the camera stopped (--sim-pid),
             the estimator reports ERROR within 2 s

Prints one JSON line of figures; exits non-zero with the reason when a check fails.
"""
import argparse
import json
import math
import os
import signal
import sys
import time

import rclpy
from probe_common import fail, spin_for
from rclpy.qos import QoSProfile, ReliabilityPolicy, HistoryPolicy, qos_profile_sensor_data
from sensor_msgs.msg import Image
from cartpole_msgs.msg import CartPoleAction, CartPoleState
from rcl_interfaces.msg import Log
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus

NS = "/cartpole"
WANT_TOPICS = {
    "/cartpole/image_raw": "sensor_msgs/msg/Image",
    "/cartpole/true_state": "cartpole_msgs/msg/CartPoleState",
    "/cartpole/estimated_state": "cartpole_msgs/msg/CartPoleState",
    "/cartpole/applied_action": "cartpole_msgs/msg/CartPoleAction",
    "/cartpole/action": "cartpole_msgs/msg/CartPoleAction",
}
RANGES = (4.8, 4.0, 0.418, 6.0)
RELIABLE = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE, history=HistoryPolicy.KEEP_LAST)


def check_graph(node, args):
    want_nodes = {"camera_sim", "estimator", "controller"}
    found, topics = set(), {}

    def complete():
        nonlocal found, topics
        found = {n for n, ns in node.get_node_names_and_namespaces() if ns == NS}
        topics = {t: ts for t, ts in node.get_topic_names_and_types()}
        return want_nodes <= found and all(t in topics for t in WANT_TOPICS)

    spin_for(node, args.timeout, complete)
    if not want_nodes <= found:
        fail(f"nodes missing from the graph: {sorted(want_nodes - found)}", nodes=sorted(found))
    for t, ty in WANT_TOPICS.items():
        if ty not in topics.get(t, []):
            fail(f"topic {t} has types {topics.get(t)}, want {ty}")
    pubs = {i.node_name for i in node.get_publishers_info_by_topic("/cartpole/estimated_state")}
    if "estimator" not in pubs:
        fail(f"/cartpole/estimated_state publishers are {sorted(pubs)}")
    return {"nodes": sorted(found), "topics": {t: topics[t] for t in WANT_TOPICS}}


def check_values(node, args):
    images, truths, errors = [], {}, []
    estimates = {}

    def on_image(m):
        images.append((m.width, m.height, m.encoding, m.step, len(m.data), bytes(m.data[:3])))

    def on_truth(m):
        truths[(m.episode, m.step)] = (m.x, m.x_dot, m.theta, m.theta_dot)

    covariances = []

    def on_estimate(m):
        estimates[(m.episode, m.step)] = (m.x, m.x_dot, m.theta, m.theta_dot)
        covariances.append(list(m.covariance))

    node.create_subscription(Image, "/cartpole/image_raw", on_image, qos_profile_sensor_data)
    node.create_subscription(CartPoleState, "/cartpole/true_state", on_truth, RELIABLE)
    node.create_subscription(CartPoleState, "/cartpole/estimated_state", on_estimate, RELIABLE)
    t0 = time.monotonic()
    spin_for(node, args.seconds)
    elapsed = time.monotonic() - t0
    if not images:
        fail("no image arrived")
    w, h, enc, step, n, first = images[-1]
    if (w, h, enc) != (args.width, args.height, "rgb8") or step != 3 * w or n != step * h:
        fail(f"image header/payload wrong: {images[-1][:5]}")
    # gymnasium's background is white: the top-left pixel of a rendered frame.
    if first != b"\xff\xff\xff":
        fail(f"top-left pixel is {list(first)}, want white")
    for key, est in estimates.items():
        if key in truths:
            errors.append([e - t for e, t in zip(est, truths[key])])
    if len(errors) < 20:
        fail(f"only {len(errors)} estimates could be matched with true states")
    rmse_pct = [100 * math.sqrt(sum(e[i] ** 2 for e in errors) / len(errors)) / RANGES[i] for i in range(4)]
    if max(rmse_pct) > args.max_rmse_pct:
        fail(f"estimate RMSE % {rmse_pct} above {args.max_rmse_pct}", rmse_pct=rmse_pct)
    if args.want_covariance:
        # The EKF's covariance: symmetric, positive variances, on every estimate.
        for c in covariances:
            if not all(c[i * 5] > 0 for i in range(4)) or any(abs(c[r * 4 + k] - c[k * 4 + r]) > 1e-12 for r in range(4) for k in range(4)):
                fail(f"covariance is not a covariance: {c}")
    rate = len(images) / elapsed
    if rate < args.min_image_rate:
        fail(f"images arrived at {rate:.1f} Hz, want >= {args.min_image_rate}", images=len(images))
    return {"images": len(images), "image_rate_hz": rate, "matched_estimates": len(errors), "rmse_pct": rmse_pct,
            "variances": covariances[-1][::5] if covariances else None}


def check_commands(node, args):
    """Acts as the controller: for true state k, commands step k+1 with a pattern no hold or
    policy would produce; the sim must apply exactly those."""
    sent, applied = {}, {}
    pub = node.create_publisher(CartPoleAction, "/cartpole/action", RELIABLE)

    def pattern(step):
        return (step // 3) % 2

    def on_truth(m):
        cmd = CartPoleAction()
        cmd.header = m.header
        cmd.episode, cmd.step = m.episode, m.step + 1
        cmd.action = pattern(cmd.step)
        pub.publish(cmd)
        sent[(cmd.episode, cmd.step)] = cmd.action

    def on_applied(m):
        applied[(m.episode, m.step)] = m.action

    node.create_subscription(CartPoleState, "/cartpole/true_state", on_truth, RELIABLE)
    node.create_subscription(CartPoleAction, "/cartpole/applied_action", on_applied, RELIABLE)
    spin_for(node, args.seconds)
    # Warm-up steps (0..3) are random by design; a new episode starts when the pole falls.
    keys = [k for k in sent if k in applied and k[1] >= 4]
    agree = sum(sent[k] == applied[k] for k in keys)
    if len(keys) < 30 or agree < 0.95 * len(keys):
        fail(f"sim applied {agree} of {len(keys)} rclpy commands", commanded=len(sent))
    return {"commands_checked": len(keys), "applied_as_sent": agree}


def check_rosout(node, args):
    """A second camera on the estimator's topic: the estimator refuses it with a warning, which
    must arrive on /rosout as a WARN from logger `cartpole.estimator`."""
    logs = []
    node.create_subscription(Log, "/rosout", logs.append, QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE))
    pub = node.create_publisher(Image, "/cartpole/image_raw", RELIABLE)
    spin_for(node, args.timeout, lambda: pub.get_subscription_count() > 0)
    spin_for(node, 1.0)

    def found():
        return any(m.name == "cartpole.estimator" and int(m.level) == 30 and "refusing" in m.msg for m in logs)

    img = Image()
    img.width = img.height = 8
    img.encoding, img.step = "rgb8", 24
    img.data = bytes(192)
    end = time.monotonic() + args.seconds
    while time.monotonic() < end and not found():
        img.header.stamp = node.get_clock().now().to_msg()
        pub.publish(img)
        spin_for(node, 0.2)
    hits = [m for m in logs if m.name == "cartpole.estimator" and int(m.level) == 30 and "refusing" in m.msg]
    if not hits:
        fail("no WARN from cartpole.estimator about the second camera on /rosout",
             seen=sorted({(m.name, int(m.level)) for m in logs}))
    return {"rosout_loggers": sorted({m.name for m in logs}), "example": hits[0].msg[:200]}


def check_diagnostics(node, args):
    latest = {}
    errors = []

    def on_diag(m):
        for st in m.status:
            level = int.from_bytes(st.level, "little") if isinstance(st.level, bytes) else int(st.level)
            latest[st.name] = (level, st.message, {kv.key: kv.value for kv in st.values}, time.monotonic())
            if st.name == "/cartpole/estimator" and level == 2:
                errors.append((time.monotonic(), st.message))

    node.create_subscription(DiagnosticArray, "/diagnostics", on_diag, RELIABLE)
    want = ["/cartpole/camera_sim", "/cartpole/estimator", "/cartpole/controller"]

    def all_ok():
        return all(n in latest and latest[n][0] == 0 for n in want)

    spin_for(node, args.timeout, all_ok)
    if not all_ok():
        fail("not every node reported OK on /diagnostics",
             latest={n: latest[n][:2] for n in latest})
    ok = {n: latest[n][2] for n in want}
    # The camera stops: the estimator must say ERROR within 2 s.
    errors.clear()
    os.kill(args.sim_pid, signal.SIGINT)
    stopped = time.monotonic()
    spin_for(node, 4.0, lambda: bool(errors))
    if not errors:
        fail("no ERROR from the estimator after the camera stopped",
             estimator=latest.get("/cartpole/estimator", (None,))[:2])
    delay = errors[0][0] - stopped
    if delay > 2.0:
        fail(f"the estimator's ERROR came {delay:.2f} s after the camera stopped", message=errors[0][1])
    return {"ok_values": ok, "error_after_s": round(delay, 3), "error_message": errors[0][1]}


def main():
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("check", choices=["graph", "values", "command", "rosout", "diagnostics"])
    p.add_argument("--sim-pid", type=int, help="diagnostics: the camera node to stop")
    p.add_argument("--seconds", type=float, default=5.0)
    p.add_argument("--timeout", type=float, default=20.0)
    p.add_argument("--width", type=int, default=128)
    p.add_argument("--height", type=int, default=128)
    p.add_argument("--max-rmse-pct", type=float, default=6.0)
    p.add_argument("--min-image-rate", type=float, default=25.0)
    p.add_argument("--want-covariance", action="store_true", help="estimates carry the EKF's covariance")
    args = p.parse_args()
    rclpy.init()
    node = rclpy.create_node(f"interop_probe_{args.check}")
    try:
        if args.check == "graph":
            figures = check_graph(node, args)
        elif args.check == "values":
            figures = check_values(node, args)
        elif args.check == "rosout":
            figures = check_rosout(node, args)
        elif args.check == "diagnostics":
            figures = check_diagnostics(node, args)
        else:
            figures = check_commands(node, args)
    finally:
        node.destroy_node()
        rclpy.shutdown()
    print(json.dumps({"ok": True, "check": args.check, **figures}))


if __name__ == "__main__":
    main()
