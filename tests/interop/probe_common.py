"""Helpers the rclpy probes share: report a failure as the JSON line the Rust tests read, and
spin a node for a while or until a condition holds."""
import json
import sys
import time

import rclpy


def fail(msg, **figures):
    print(json.dumps({"ok": False, "error": msg, **figures}))
    sys.exit(1)


def spin_for(node, seconds, until=lambda: False):
    end = time.monotonic() + seconds
    while time.monotonic() < end and not until():
        rclpy.spin_once(node, timeout_sec=0.05)
    return until()
