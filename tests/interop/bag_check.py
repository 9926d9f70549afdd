"""Reads a bag that `cartpole launch --record DIR` wrote (a rosbag2 directory) with two readers
we did not write (mcap + mcap-ros2-support on its .mcap file; rosbags on the directory, through
its metadata.yaml, and on the bare .mcap file), checks counts and values against the launch's
JSON report, and then writes a rosbag2 bag of its own with rosbags (other topics, a driver's
stamps) for `cartpole estimate --bag` to read.

usage: bag_check.py BAG_DIR LAUNCH.json MSG_DIR OUT_BAG_DIR  -> prints a JSON summary
"""
import json
import sys
from pathlib import Path

import numpy as np
import yaml
from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory
from rosbags.highlevel import AnyReader
from rosbags.rosbag2 import StoragePlugin, Writer
from rosbags.typesys import Stores, get_types_from_msg, get_typestore

bag_dir, launch_json, msg_dir, out_dir = (Path(a) for a in sys.argv[1:5])
bag = next(bag_dir.glob("*.mcap"))
launch = json.loads(launch_json.read_text())
frames = launch["frames_published"]
truth = {(e["episode"], k): s for e in launch["camera_sim"]["episodes"] for k, s in enumerate(e["states"])}
checks = {}


def check(name, ok, detail=""):
    checks[name] = bool(ok)
    if not ok:
        print(f"FAILED {name}: {detail}", file=sys.stderr)


def cart_column(img, k):
    """Centre of the cart in the image (pixel-centre convention), from a row through the cart
    below the track line: the darkness-weighted mean column."""
    h, w = img.shape[:2]
    row = int(h - 90.0 * h / 400.0)
    dark = 255.0 - img[row].astype(float).mean(axis=1)
    cols = np.arange(w) + 0.5
    return float((dark * cols).sum() / dark.sum())


# --- reader 1: mcap + mcap-ros2-support -------------------------------------------------------
counts, by_topic = {}, {}
with open(bag, "rb") as f:
    reader = make_reader(f, decoder_factories=[DecoderFactory()])
    header = reader.get_header()
    summary = reader.get_summary()
    check("profile is ros2", header.profile == "ros2", header.profile)
    for ch in summary.channels.values():
        sch = summary.schemas[ch.schema_id]
        check(f"{ch.topic} is cdr with a ros2msg schema", ch.message_encoding == "cdr" and sch.encoding == "ros2msg")
        qos = yaml.safe_load(ch.metadata["offered_qos_profiles"])
        check(f"{ch.topic} has offered_qos_profiles", isinstance(qos, list) and qos[0]["reliability"] in (1, 2))
    chunks = summary.chunk_indexes
    check("chunks are zstd", chunks and all(c.compression == "zstd" for c in chunks))
    for schema, channel, message, msg in reader.iter_decoded_messages():
        counts[channel.topic] = counts.get(channel.topic, 0) + 1
        check("log and publish times are set", message.log_time > 0 and message.publish_time > 0)
        by_topic.setdefault(channel.topic, []).append(msg)

largest_frame = max(len(m.data) for m in by_topic["/cartpole/image_raw"])
check("a chunk holds more than one frame", max(c.uncompressed_size for c in chunks) > largest_frame)
check("one image per frame", counts["/cartpole/image_raw"] == frames, (counts, frames))
check("one true state per frame", counts["/cartpole/true_state"] == frames)
check("one applied action per frame", counts["/cartpole/applied_action"] == frames)
check("one camera info per frame", counts["/cartpole/camera_info"] == frames)
check("every estimate", counts["/cartpole/estimated_state"] == launch["estimator"]["states_published"])
check("every command", counts["/cartpole/action"] == launch["controller"]["actions_published"])
wrong = [(s.episode, s.step) for s in by_topic["/cartpole/true_state"]
         if [s.x, s.x_dot, s.theta, s.theta_dot] != truth[(s.episode, s.step)]]
check("true states equal the run's, bit for bit", not wrong, wrong[:5])

info = by_topic["/cartpole/camera_info"][0]
fx, cx = info.k[0], info.k[2]
states_by_stamp = {(s.header.stamp.sec, s.header.stamp.nanosec): s for s in by_topic["/cartpole/true_state"]}
worst = 0.0
for img in by_topic["/cartpole/image_raw"][::50]:
    pixels = np.frombuffer(bytes(img.data), np.uint8).reshape(img.height, img.step)[:, : img.width * 3]
    pixels = pixels.reshape(img.height, img.width, 3)
    s = states_by_stamp[(img.header.stamp.sec, img.header.stamp.nanosec)]
    worst = max(worst, abs(cart_column(pixels, 0) - (fx * s.x + cx)))
check("each image shows the cart where camera_info puts its true x (within 1 px)", worst < 1.0, worst)

# --- reader 2: rosbags ------------------------------------------------------------------------
typestore = get_typestore(Stores.ROS2_JAZZY)
with AnyReader([bag], default_typestore=typestore) as reader:
    file_counts = {c.topic: c.msgcount for c in reader.connections}
rb_counts = {}
with AnyReader([bag_dir], default_typestore=typestore) as reader:
    meta_counts = {c.topic: c.msgcount for c in reader.connections}
    estimates = {}
    for conn, t, raw in reader.messages():
        rb_counts[conn.topic] = rb_counts.get(conn.topic, 0) + 1
        if conn.topic == "/cartpole/estimated_state":
            m = reader.deserialize(raw, conn.msgtype)
            estimates[(m.episode, m.step)] = m
        elif conn.topic == "/cartpole/image_raw" and rb_counts[conn.topic] == 1:
            m = reader.deserialize(raw, conn.msgtype)
            check("rosbags decodes an image", m.encoding == "rgb8" and len(m.data) == m.step * m.height)
check("rosbags counts what mcap counts", rb_counts == counts, (rb_counts, counts))
check("metadata.yaml counts what the file holds", {t: n for t, n in meta_counts.items() if n} == counts, meta_counts)
check("rosbags reads the bare .mcap file too", {t: n for t, n in file_counts.items() if n} == counts, file_counts)
errs = np.array([[e.x - truth[k][0], e.theta - truth[k][2]] for k, e in estimates.items() if k in truth])
check("recorded estimates track the truth", np.abs(errs).mean(axis=0).max() < 0.05, errs.mean(axis=0))

# --- a bag written by rosbags: other topics, a driver's stamps --------------------------------
store = get_typestore(Stores.ROS2_JAZZY)
types = {}
for name in ("CartPoleState", "CartPoleAction"):
    types.update(get_types_from_msg((msg_dir / f"{name}.msg").read_text(), f"cartpole_msgs/msg/{name}"))
store.register(types)
Image, Header, Time = (store.types[n] for n in ("sensor_msgs/msg/Image", "std_msgs/msg/Header", "builtin_interfaces/msg/Time"))
Action, State = store.types["cartpole_msgs/msg/CartPoleAction"], store.types["cartpole_msgs/msg/CartPoleState"]


def stamp(ns):
    return Time(sec=ns // 10**9, nanosec=ns % 10**9)


def ns_of(t):
    return t.sec * 10**9 + t.nanosec


written = 0
with Writer(out_dir, version=9, storage_plugin=StoragePlugin.MCAP) as w:
    c_img = w.add_connection("/camera/image_raw", Image.__msgtype__, typestore=store)
    c_act = w.add_connection("/rig/applied_action", Action.__msgtype__, typestore=store)
    c_enc = w.add_connection("/rig/encoders", State.__msgtype__, typestore=store)
    actions = {ns_of(a.header.stamp): a for a in by_topic["/cartpole/applied_action"]}
    images = by_topic["/cartpole/image_raw"]
    for i, (img, s) in enumerate(zip(images, by_topic["/cartpole/true_state"])):
        t = ns_of(img.header.stamp)
        # A real actuator driver stamps when it acted: after the frame, before the next one (a
        # lockstep run's frames are ~3 ms apart, a 30 Hz camera's 33 ms).
        gap = ns_of(images[i + 1].header.stamp) - t if i + 1 < len(images) else 30_000_000
        acted = t + min(5_000_000, gap // 3)
        msg = Image(header=Header(stamp=stamp(t), frame_id="camera"), height=img.height, width=img.width,
                    encoding=img.encoding, is_bigendian=0, step=img.step, data=np.frombuffer(bytes(img.data), np.uint8))
        w.write(c_img, t, store.serialize_cdr(msg, Image.__msgtype__))
        enc = State(header=Header(stamp=stamp(t), frame_id="encoders"), step=s.step, episode=s.episode,
                    x=s.x, x_dot=s.x_dot, theta=s.theta, theta_dot=s.theta_dot, covariance=np.zeros(16))
        w.write(c_enc, t + 1000, store.serialize_cdr(enc, State.__msgtype__))
        a = actions[t]
        act = Action(header=Header(stamp=stamp(acted), frame_id="actuator"), step=a.step,
                     episode=a.episode, action=a.action)
        w.write(c_act, acted, store.serialize_cdr(act, Action.__msgtype__))
        written += 1

print(json.dumps({"checks": checks, "counts": counts, "rosbags_bag_frames": written,
                  "cart_column_worst_px": worst}))
sys.exit(0 if all(checks.values()) else 1)
