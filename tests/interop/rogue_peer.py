"""A hostile participant on the loop's DDS domain: a plain rclpy node, no keys, as anyone on the
network could run. While it runs it
  - answers every true state with "push right" for the next 17 steps on /cartpole/action;
  - twice a second sends a frame and an applied action stamped at the end of time
    (sec = 2^31 - 1), and an estimated state for step 2^63 with x = 1e39.
Writes one JSON line of what it sent to --out when it stops (SIGINT/SIGTERM or --seconds), and
touches --ready once its publishers exist.
"""
import argparse
import json
import signal
import time
from pathlib import Path

import rclpy
from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy
from builtin_interfaces.msg import Time
from sensor_msgs.msg import Image
from cartpole_msgs.msg import CartPoleAction, CartPoleState

RELIABLE = QoSProfile(depth=100, reliability=ReliabilityPolicy.RELIABLE, history=HistoryPolicy.KEEP_LAST)
END_OF_TIME = Time(sec=2**31 - 1, nanosec=0)

p = argparse.ArgumentParser()
p.add_argument("--seconds", type=float, default=120.0)
p.add_argument("--ready", required=True)
p.add_argument("--out", required=True)
p.add_argument("--side", type=int, default=128)
args = p.parse_args()

rclpy.init()
node = rclpy.create_node("rogue")
sent = {"commands": 0, "frames": 0, "applied_actions": 0, "estimates": 0, "states_heard": 0}
# How many readers each garbage publisher had matched at each tick (what discovery let through).
readers = {"commands": [], "frames": [], "applied_actions": [], "estimates": []}
cmd_pub = node.create_publisher(CartPoleAction, "/cartpole/action", RELIABLE)
img_pub = node.create_publisher(Image, "/cartpole/image_raw", RELIABLE)
act_pub = node.create_publisher(CartPoleAction, "/cartpole/applied_action", RELIABLE)
est_pub = node.create_publisher(CartPoleState, "/cartpole/estimated_state", RELIABLE)


def on_truth(s):
    sent["states_heard"] += 1
    for k in range(1, 18):
        m = CartPoleAction()
        m.header = s.header
        m.episode, m.step, m.action = s.episode, s.step + k, 1
        cmd_pub.publish(m)
        sent["commands"] += 1


node.create_subscription(CartPoleState, "/cartpole/true_state", on_truth, RELIABLE)


def garbage():
    for key, pub in (("commands", cmd_pub), ("frames", img_pub), ("applied_actions", act_pub), ("estimates", est_pub)):
        readers[key].append(pub.get_subscription_count())
    img = Image()
    img.header.stamp = END_OF_TIME
    img.height = img.width = args.side
    img.encoding, img.step = "rgb8", 3 * args.side
    img.data = bytes(range(256)) * (3 * args.side * args.side // 256)
    img_pub.publish(img)
    sent["frames"] += 1
    a = CartPoleAction()
    a.header.stamp = END_OF_TIME
    a.episode, a.step, a.action = 0, 0, 1
    act_pub.publish(a)
    sent["applied_actions"] += 1
    e = CartPoleState()
    e.header.stamp = END_OF_TIME
    e.episode, e.step = 0, 2**63
    e.x, e.x_dot, e.theta, e.theta_dot = 1e39, 0.0, 0.0, 0.0
    est_pub.publish(e)
    sent["estimates"] += 1


node.create_timer(0.5, garbage)
stop = False


def on_signal(*_):
    global stop
    stop = True


signal.signal(signal.SIGINT, on_signal)
signal.signal(signal.SIGTERM, on_signal)
Path(args.ready).touch()
end = time.monotonic() + args.seconds
while not stop and time.monotonic() < end:
    rclpy.spin_once(node, timeout_sec=0.05)
Path(args.out).write_text(json.dumps({**sent, "readers": readers}) + "\n")
node.destroy_node()
rclpy.shutdown()
