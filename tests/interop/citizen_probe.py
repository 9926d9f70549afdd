"""rclpy side of the ROS-conventions test: a real ROS 2 node (Kilted, Fast DDS) checks that our
nodes follow rcl's conventions.

  params --node /rig7/cam   -- the node started with `--ros-args -r __ns:=/rig7 -r __node:=cam
        -r true_state:=/rig7/truth -p rate:=20.0 --params-file ...` is in the graph under that
        name with its remapped topics, and its parameters answer rcl_interfaces' services:
        list, describe (description, range, read-only), get (the -p and params-file values),
        set (a good rate, seen on the wire; one out of range and one read-only, both refused
        with a reason), with the change on /parameter_events; its /diagnostics status and its
        /rosout logger carry the new name.
  rigs --rigs /rig1 /rig2   -- two launches side by side, each loop on its own topics: every
        rig's estimated states arrive on <rig>/estimated_state and its nodes are <rig>/...
  clock   -- a lockstep launch with use_sim_time: /clock advances 0.02 s a step, the estimates
        are stamped with those times, and an rclpy node with use_sim_time reads them as now.

Prints one JSON line of figures; exits non-zero with the reason when a check fails.
"""
import argparse
import json
import sys
import time

import rclpy
from probe_common import fail, spin_for
from rclpy.qos import QoSProfile, ReliabilityPolicy, HistoryPolicy, qos_profile_sensor_data
from rcl_interfaces.msg import Log, ParameterEvent, ParameterType, ParameterValue, Parameter
from rcl_interfaces.srv import DescribeParameters, GetParameters, ListParameters, SetParameters
from diagnostic_msgs.msg import DiagnosticArray
from sensor_msgs.msg import Image
from cartpole_msgs.msg import CartPoleState
from rosgraph_msgs.msg import Clock
import rclpy.parameter

RELIABLE = QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE, history=HistoryPolicy.KEEP_LAST)


def call(node, srv_type, name, request, timeout):
    client = node.create_client(srv_type, name)
    if not client.wait_for_service(timeout_sec=timeout):
        fail(f"service {name} did not appear")
    future = client.call_async(request)
    spin_for(node, timeout, future.done)
    if not future.done():
        fail(f"no answer from {name}")
    return future.result()


def value_of(v):
    t = v.type
    return {ParameterType.PARAMETER_BOOL: v.bool_value, ParameterType.PARAMETER_INTEGER: v.integer_value,
            ParameterType.PARAMETER_DOUBLE: v.double_value, ParameterType.PARAMETER_STRING: v.string_value,
            ParameterType.PARAMETER_NOT_SET: None}.get(t, ("type", t))


def image_rate(node, topic, seconds):
    stamps = []
    sub = node.create_subscription(Image, topic, lambda m: stamps.append(time.monotonic()), qos_profile_sensor_data)
    spin_for(node, seconds)
    node.destroy_subscription(sub)
    return (len(stamps) - 1) / (stamps[-1] - stamps[0]) if len(stamps) > 2 else 0.0


def check_params(node, args):
    target = args.node
    ns, name = target.rsplit("/", 1)
    events, diags, logs = [], {}, []
    node.create_subscription(ParameterEvent, "/parameter_events", events.append, RELIABLE)
    node.create_subscription(Log, "/rosout", logs.append, RELIABLE)

    def on_diag(m):
        for st in m.status:
            diags[st.name] = st.message
    node.create_subscription(DiagnosticArray, "/diagnostics", on_diag, RELIABLE)

    def in_graph():
        return (name, ns) in node.get_node_names_and_namespaces()
    if not spin_for(node, args.timeout, in_graph):
        fail(f"{target} is not in the graph", nodes=node.get_node_names_and_namespaces())
    topics = dict(node.get_topic_names_and_types())
    want = [f"{ns}/image_raw", args.remapped_to]
    if not all(t in topics for t in want) or f"{ns}/true_state" in topics:
        fail("the node's topics are not where its namespace and remap put them", topics=sorted(topics))

    listed = call(node, ListParameters, f"{target}/list_parameters", ListParameters.Request(), args.timeout).result.names
    for p in ["rate", "missing_command", "lockstep", "use_sim_time", "image_topic"]:
        if p not in listed:
            fail(f"list_parameters lacks {p}", listed=list(listed))
    described = call(node, DescribeParameters, f"{target}/describe_parameters",
                     DescribeParameters.Request(names=["rate", "lockstep", "missing_command"]), args.timeout).descriptors
    rate_d, lockstep_d, missing_d = described
    if not (rate_d.type == ParameterType.PARAMETER_DOUBLE and not rate_d.read_only
            and rate_d.description.startswith("--rate:") and len(rate_d.floating_point_range) == 1
            and rate_d.floating_point_range[0].to_value == 1000.0):
        fail("rate's descriptor is not a live double with a range and the flag's help", descriptor=str(rate_d))
    if not (lockstep_d.read_only and lockstep_d.type == ParameterType.PARAMETER_BOOL):
        fail("lockstep's descriptor is not a read-only bool", descriptor=str(lockstep_d))
    if "push-right" not in missing_d.additional_constraints:
        fail("missing_command's descriptor does not list its choices", descriptor=str(missing_d))

    def get(names):
        r = call(node, GetParameters, f"{target}/get_parameters", GetParameters.Request(names=names), args.timeout)
        return [value_of(v) for v in r.values]
    rate, missing, seed = get(["rate", "missing_command", "seed"])
    if (rate, missing, seed) != (args.want_rate, args.want_missing, args.want_seed):
        fail("get_parameters does not give the -p / params-file values",
             got=[rate, missing, seed], want=[args.want_rate, args.want_missing, args.want_seed])
    before_hz = image_rate(node, f"{ns}/image_raw", 3.0)

    def param(n, **value):
        return Parameter(name=n, value=ParameterValue(**value))
    results = call(node, SetParameters, f"{target}/set_parameters", SetParameters.Request(parameters=[
        param("rate", type=ParameterType.PARAMETER_DOUBLE, double_value=args.new_rate),
        param("rate", type=ParameterType.PARAMETER_DOUBLE, double_value=5000.0),
        param("lockstep", type=ParameterType.PARAMETER_BOOL, bool_value=True),
    ]), args.timeout).results
    good, too_fast, read_only = results
    if not good.successful:
        fail("a good rate was refused", reason=good.reason)
    if too_fast.successful or "outside" not in too_fast.reason:
        fail("a rate out of range was not refused with a reason", reason=too_fast.reason)
    if read_only.successful or "read-only" not in read_only.reason:
        fail("a read-only parameter was changed", reason=read_only.reason)
    if get(["rate"]) != [args.new_rate]:
        fail("the good rate was not kept, or a refused one was", rate=get(["rate"]))
    after_hz = image_rate(node, f"{ns}/image_raw", 3.0)
    if not (abs(before_hz - args.want_rate) < 0.15 * args.want_rate and abs(after_hz - args.new_rate) < 0.15 * args.new_rate):
        fail("the frame rate on the wire did not follow the parameter", before_hz=before_hz, after_hz=after_hz)

    def changed():
        return any(e.node == target and any(p.name == "rate" and p.value.double_value == args.new_rate
                                            for p in e.changed_parameters) for e in events)
    if not spin_for(node, 3.0, changed):
        fail("no ParameterEvent for the change", events=[(e.node, [p.name for p in e.changed_parameters]) for e in events])
    logger = ".".join(t for t in target.split("/") if t)
    if not spin_for(node, 3.0, lambda: target in diags):
        fail("no /diagnostics status under the node's new name", statuses=sorted(diags))
    if not any(m.name == logger for m in logs):
        fail(f"no /rosout message from logger {logger}", loggers=sorted({m.name for m in logs}))
    return {"parameters": len(listed), "image_hz_before": round(before_hz, 2), "image_hz_after": round(after_hz, 2),
            "refusals": [too_fast.reason, read_only.reason], "logger": logger}


def check_rigs(node, args):
    seen = {rig: 0 for rig in args.rigs}
    for rig in args.rigs:
        node.create_subscription(CartPoleState, f"{rig}/estimated_state",
                                 lambda m, rig=rig: seen.__setitem__(rig, seen[rig] + 1), RELIABLE)

    def all_seen():
        return all(n >= args.min_estimates for n in seen.values())
    spin_for(node, args.timeout, all_seen)
    nodes = node.get_node_names_and_namespaces()
    for rig in args.rigs:
        for want in ["camera_sim", "estimator", "controller"]:
            if (want, rig) not in nodes:
                fail(f"{rig}/{want} is not in the graph", nodes=nodes, starved=True)
    if not all_seen():
        fail("a rig's estimates did not arrive on its own topic", seen=seen, starved=True)
    topics = [t for t, _ in node.get_topic_names_and_types()]
    if any(t.startswith("/cartpole/") for t in topics):
        fail("a rig published under the default namespace", topics=topics)
    return {"estimates_seen": seen}


def check_clock(node, args):
    ticks, stamps = [], []
    node.create_subscription(Clock, "/clock", lambda m: ticks.append(m.clock.sec * 10**9 + m.clock.nanosec),
                             QoSProfile(depth=1000, reliability=ReliabilityPolicy.BEST_EFFORT))
    node.create_subscription(CartPoleState, "/cartpole/estimated_state",
                             lambda m: stamps.append(m.header.stamp.sec * 10**9 + m.header.stamp.nanosec), RELIABLE)
    spin_for(node, args.timeout, lambda: len(ticks) >= 100 and len(stamps) >= 50)
    if len(ticks) < 100 or len(stamps) < 50:
        fail("too few /clock ticks or estimates", ticks=len(ticks), estimates=len(stamps), starved=True)
    step = 20_000_000
    if any(t % step for t in ticks) or any(b <= a for a, b in zip(ticks, ticks[1:])):
        fail("/clock does not advance in steps of 0.02 s", first=ticks[:10])
    if any(s % step for s in stamps) or max(stamps) > max(ticks) + step:
        fail("estimates are not stamped with the simulated clock", first=stamps[:10], clock=ticks[-1])
    now = node.get_clock().now().nanoseconds
    if not (ticks[0] <= now <= 10**6 * 10**9):
        fail("an rclpy node with use_sim_time does not read the simulated clock", now_ns=now)
    return {"clock_ticks": len(ticks), "estimates": len(stamps), "sim_time_s": now / 1e9,
            "last_estimate_stamp_s": stamps[-1] / 1e9}


def main():
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("check", choices=["params", "rigs", "clock"])
    p.add_argument("--node", default="/rig7/cam")
    p.add_argument("--remapped-to", default="/rig7/truth")
    p.add_argument("--want-rate", type=float, default=20.0)
    p.add_argument("--want-missing", default="push-right")
    p.add_argument("--want-seed", type=int, default=5)
    p.add_argument("--new-rate", type=float, default=10.0)
    p.add_argument("--rigs", nargs="+", default=["/rig1", "/rig2"])
    p.add_argument("--min-estimates", type=int, default=20)
    p.add_argument("--timeout", type=float, default=30.0)
    args = p.parse_args()
    rclpy.init()
    # The clock check's node follows the simulated clock, as any ROS tool with use_sim_time.
    overrides = [rclpy.parameter.Parameter("use_sim_time", value=args.check == "clock")]
    node = rclpy.create_node(f"citizen_probe_{args.check}", parameter_overrides=overrides)
    checks = {"params": check_params, "rigs": check_rigs, "clock": check_clock}
    try:
        figures = checks[args.check](node, args)
    finally:
        node.destroy_node()
        rclpy.shutdown()
    print(json.dumps({"ok": True, "check": args.check, **figures}))


if __name__ == "__main__":
    main()
