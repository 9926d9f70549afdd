#!/usr/bin/env python3
"""A small stand-in for ros2cli, for users with rclpy but without ros2cli (e.g. PyPI's wheels):

    ros_tool.py node list
    ros_tool.py topic list [-t]
    ros_tool.py topic echo /cartpole/estimated_state [--count N] [--qos reliable|sensor]

`topic echo` resolves the message type from the graph, prints each message as YAML (arrays of
more than 32 items, like image data, are shortened) and follows the publisher's reliability.
"""
import argparse
import importlib
import sys
import time

import rclpy
from rclpy.qos import QoSProfile, ReliabilityPolicy, qos_profile_sensor_data


def message_class(type_name):
    pkg, kind, name = type_name.split("/")
    return getattr(importlib.import_module(f"{pkg}.{kind}"), name)


def to_yaml(msg, indent=0):
    pad = "  " * indent
    lines = []
    for field in msg.get_fields_and_field_types():
        value = getattr(msg, field)
        if hasattr(value, "get_fields_and_field_types"):
            lines.append(f"{pad}{field}:")
            lines.append(to_yaml(value, indent + 1))
        elif hasattr(value, "__len__") and not isinstance(value, str) and len(value) > 32:
            lines.append(f"{pad}{field}: '<sequence of {len(value)} items>'")
        elif hasattr(value, "tolist"):
            lines.append(f"{pad}{field}: {value.tolist()}")
        elif isinstance(value, (bytes, list, tuple)):
            lines.append(f"{pad}{field}: {list(value)}")
        else:
            lines.append(f"{pad}{field}: {value!r}" if isinstance(value, str) else f"{pad}{field}: {value}")
    return "\n".join(lines)


def wait_for_graph(node, seconds=2.0):
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        rclpy.spin_once(node, timeout_sec=0.1)


def main():
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = p.add_subparsers(dest="what", required=True)
    n = sub.add_parser("node", help="nodes in the graph")
    n.add_argument("action", choices=["list"])
    t = sub.add_parser("topic", help="topics in the graph")
    t.add_argument("action", choices=["list", "echo"])
    t.add_argument("topic", nargs="?")
    t.add_argument("-t", "--show-types", action="store_true")
    t.add_argument("--count", type=int, default=0, help="stop after N messages (0: never)")
    t.add_argument("--qos", choices=["auto", "reliable", "sensor"], default="auto")
    t.add_argument("--discovery", type=float, default=2.0, help="seconds to wait for the graph")
    args = p.parse_args()
    rclpy.init()
    node = rclpy.create_node("ros_tool")
    try:
        wait_for_graph(node, getattr(args, "discovery", 2.0))
        if args.what == "node":
            for name, ns in sorted(node.get_node_names_and_namespaces()):
                print(f"{ns.rstrip('/')}/{name}")
        elif args.action == "list":
            for name, types in sorted(node.get_topic_names_and_types()):
                print(f"{name} [{', '.join(types)}]" if args.show_types else name)
        else:
            if not args.topic:
                sys.exit("topic echo needs a topic name")
            types = dict(node.get_topic_names_and_types()).get(args.topic)
            if not types:
                sys.exit(f"topic {args.topic} is not in the graph (yet?)")
            cls = message_class(types[0])
            qos = qos_profile_sensor_data
            pubs = node.get_publishers_info_by_topic(args.topic)
            reliable = args.qos == "reliable" or (
                args.qos == "auto" and pubs and all(i.qos_profile.reliability == ReliabilityPolicy.RELIABLE for i in pubs))
            if reliable:
                qos = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE)
            seen = [0]

            def on_msg(msg):
                print(to_yaml(msg))
                print("---", flush=True)
                seen[0] += 1

            node.create_subscription(cls, args.topic, on_msg, qos)
            while rclpy.ok() and (args.count == 0 or seen[0] < args.count):
                rclpy.spin_once(node, timeout_sec=0.1)
    except KeyboardInterrupt:
        pass
    finally:
        node.destroy_node()
        rclpy.try_shutdown()


if __name__ == "__main__":
    main()
