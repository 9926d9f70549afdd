"""Zenoh peers we did not write, from PyPI's eclipse-zenoh (the Zenoh project's own bindings).

  zenoh_peer.py router LISTEN_ENDPOINT
      A Zenoh router (what `zenohd` is) listening on LISTEN_ENDPOINT, until SIGINT/SIGTERM.
  zenoh_peer.py listen ROUTER_ENDPOINT SECONDS OUT_JSON [DOMAIN]
      A client of that router subscribing to the estimator's /cartpole/estimated_state as
      rmw_zenoh keys it (<domain>/<topic>/<type>/<type hash>), decoding each sample's CDR with
      rosbags against msgs/msg/CartPoleState.msg, and to the camera's /cartpole/image_raw
      (sensor_msgs/Image, its first 10 frames), for SECONDS after the first state (or until SIGINT/SIGTERM); then
      calls the camera sim's get_parameters service (rcl_interfaces/srv/GetParameters, as
      rmw_zenoh queries a service: CDR request, attachment of sequence number, time, GID) for
      `rate`; writes what it read to OUT_JSON.
"""

import json
import math
import os
import pathlib
import signal
import struct
import sys
import threading
import time

import zenoh
from rosbags.typesys import Stores, get_types_from_msg, get_typestore

MSG_DIR = pathlib.Path(__file__).resolve().parents[2] / "msgs" / "msg"
STATE_TYPE = "cartpole_msgs/msg/CartPoleState"


def config(mode, endpoints_key, endpoint):
    c = zenoh.Config()
    c.insert_json5("mode", json.dumps(mode))
    c.insert_json5(endpoints_key, json.dumps([endpoint]))
    # The LAN these tests build carries no multicast: nothing to scout with.
    c.insert_json5("scouting/multicast/enabled", "false")
    return c


def stop_event():
    stop = threading.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stop.set())
    return stop


def router(listen):
    stop = stop_event()
    with zenoh.open(config("router", "listen/endpoints", listen)) as session:
        print(f"router {session.zid()} listening on {listen}", flush=True)
        while not stop.wait(0.2):
            pass


IMAGES_WANTED = 10
GET_REQ = "rcl_interfaces/srv/msg/GetParameters_Request"  # rosbags files a .srv half under msg/
GET_RESP = "rcl_interfaces/srv/msg/GetParameters_Response"


def get_parameters(session, store, domain, node, names):
    """One rcl_interfaces/srv/GetParameters call over Zenoh, as rmw_zenoh makes it."""
    request = store.types[GET_REQ](names=names)
    payload = bytes(store.serialize_cdr(request, GET_REQ))
    # rmw_zenoh's attachment: sequence number, source time (i64 LE each), then the 16-byte GID
    # with its length as a varint.
    attachment = struct.pack("<qq", 1, time.time_ns()) + bytes([16]) + os.urandom(16)
    key = f"{domain}/cartpole/{node}/get_parameters/**"
    for reply in session.get(key, payload=payload, attachment=attachment, timeout=5.0):
        if reply.ok is None:
            return {"error": str(reply.err.payload.to_bytes())}
        m = store.deserialize_cdr(reply.ok.payload.to_bytes(), GET_RESP)
        return {"key": str(reply.ok.key_expr),
                "values": [{"type": v.type, "double": v.double_value, "string": v.string_value}
                           for v in m.values]}
    return {"error": "no reply"}


def listen(router_endpoint, seconds, out, domain):
    store = get_typestore(Stores.ROS2_JAZZY)
    store.register(get_types_from_msg((MSG_DIR / "CartPoleState.msg").read_text(), STATE_TYPE))
    store.register(get_types_from_msg("string[] names", GET_REQ))
    store.register(get_types_from_msg("rcl_interfaces/msg/ParameterValue[] values", GET_RESP))
    stop = stop_event()
    lock = threading.Lock()
    got = {"samples": 0, "decoded": 0, "undecodable": 0, "keys": [], "first": None, "last": None,
           "finite": True, "episodes": set(), "max_step": 0,
           "images": {"samples": 0, "decoded": 0, "undecodable": 0, "last": None}}
    first_at = []

    def on_sample(sample):
        key = str(sample.key_expr)
        payload = sample.payload.to_bytes()
        with lock:
            got["samples"] += 1
            if key not in got["keys"]:
                got["keys"].append(key)
            try:
                m = store.deserialize_cdr(payload, STATE_TYPE)
            except Exception as e:  # a refusal is counted, not fatal
                got["undecodable"] += 1
                print(f"undecodable sample on {key}: {e}", file=sys.stderr, flush=True)
                return
            state = {"stamp": m.header.stamp.sec + m.header.stamp.nanosec * 1e-9,
                     "frame_id": m.header.frame_id, "episode": m.episode, "step": m.step,
                     "x": m.x, "x_dot": m.x_dot, "theta": m.theta, "theta_dot": m.theta_dot}
            got["decoded"] += 1
            got["finite"] &= all(math.isfinite(v) for v in (m.x, m.x_dot, m.theta, m.theta_dot))
            got["episodes"].add(m.episode)
            got["max_step"] = max(got["max_step"], m.step)
            got["first"] = got["first"] or state
            got["last"] = state
            if not first_at:
                first_at.append(time.monotonic())

    def on_image(sample):
        images = got["images"]
        with lock:
            images["samples"] += 1
            try:
                m = store.deserialize_cdr(sample.payload.to_bytes(), "sensor_msgs/msg/Image")
            except Exception as e:
                images["undecodable"] += 1
                print(f"undecodable image on {sample.key_expr}: {e}", file=sys.stderr, flush=True)
                return
            images["decoded"] += 1
            images["last"] = {"width": m.width, "height": m.height, "encoding": m.encoding,
                              "step": m.step, "data_len": len(m.data)}

    key = f"{domain}/cartpole/estimated_state/**"
    with zenoh.open(config("client", "connect/endpoints", router_endpoint)) as session:
        sub = session.declare_subscriber(key, on_sample)
        images = session.declare_subscriber(f"{domain}/cartpole/image_raw/**", on_image)
        print(f"listening on {key} via {router_endpoint}", flush=True)
        while not stop.wait(0.1):
            # A few frames prove the format; every frame would double the router's load (and
            # this peer's) on the machine under test.
            if images is not None and got["images"]["samples"] >= IMAGES_WANTED:
                images.undeclare()
                images = None
            if first_at and time.monotonic() - first_at[0] >= seconds:
                break
        sub.undeclare()
        if images is not None:
            images.undeclare()
        try:
            got["parameters"] = get_parameters(session, store, domain, "camera_sim", ["rate"])
        except Exception as e:
            got["parameters"] = {"error": repr(e)}
    with lock:
        got["episodes"] = sorted(got["episodes"])
        pathlib.Path(out).write_text(json.dumps(got, indent=1))
    print(f"{got['decoded']} estimated states decoded of {got['samples']} samples", flush=True)


if __name__ == "__main__":
    if len(sys.argv) >= 3 and sys.argv[1] == "router":
        router(sys.argv[2])
    elif len(sys.argv) >= 5 and sys.argv[1] == "listen":
        listen(sys.argv[2], float(sys.argv[3]), sys.argv[4],
               int(sys.argv[5]) if len(sys.argv) > 5 else 0)
    else:
        sys.exit(__doc__)
