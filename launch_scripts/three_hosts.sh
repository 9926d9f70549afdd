#!/usr/bin/env bash
# Three "hosts" on one virtual LAN, inside the current network namespace (run it under
# launch_scripts/netns-run, so none of it touches a real network): a bridge, and for each host
# its own network namespace joined to the bridge by a veth pair, with an address of its own
# (10.77.0.1-3/24) and multicast routed onto the LAN, as three machines on one switch. Then
# camera_sim runs on host 1, the estimator on host 2 and the controller on host 3, each only
# reaching the others over the bridge (DDS discovery by multicast, data by unicast).
#
# Usage: launch_scripts/three_hosts.sh CARTPOLE_BIN OUT_DIR SECONDS [camera-sim flags...]
# EST_FLAGS adds estimator flags (e.g. EST_FLAGS="--image-transport compressed" with the sim's
# `--image-transport compressed`).
# MTU sets the LAN's MTU (default 1500, Ethernet's; 9000 is a jumbo-frame camera LAN).
# MIDDLEWARE=zenoh runs the loop over Zenoh instead, on a LAN without multicast: a Zenoh router
# on host 1 (10.77.0.1:7447; ZENOH_PYTHON is a Python with eclipse-zenoh, running
# tests/interop/zenoh_peer.py), the nodes its clients (RMW_IMPLEMENTATION=rmw_zenoh_cpp), and,
# on host 3, a foreign subscriber decoding the estimated state (OUT_DIR/listener.json).
# Writes OUT_DIR/{sim,estimator,controller}.json (each node's report) and .log files, and
# OUT_DIR/hosts.txt (each host's addresses). Needs root in the namespace (netns-run gives it).
set -euo pipefail
here="$(cd "$(dirname "$0")" && pwd)"
middleware="${MIDDLEWARE:-dds}"
mtu="${MTU:-1500}"
bin="$1"
out="$2"
seconds="$3"
shift 3
mkdir -p "$out"
holders=()
nodes=()
cleanup() {
  for p in "${nodes[@]}"; do kill -INT "$p" 2>/dev/null || true; done
  wait "${nodes[@]}" 2>/dev/null || true
  for p in "${holders[@]}"; do kill "$p" 2>/dev/null || true; done
  ip link del br-lan 2>/dev/null || true
}
trap cleanup EXIT

ip link add br-lan type bridge
# No IGMP querier on this LAN: without snooping off the bridge would stop forwarding the
# multicast discovery traffic once its snooping table timed out.
ip link set br-lan type bridge mcast_snooping 0
ip link set br-lan up

for i in 1 2 3; do
  # A process holding a fresh network namespace: the host.
  unshare -n sleep infinity &
  pid=$!
  holders+=("$pid")
  # Wait until the holder is in its own namespace.
  for _ in $(seq 50); do
    [ "$(readlink /proc/$pid/ns/net)" != "$(readlink /proc/self/ns/net)" ] && break
    sleep 0.05
  done
  ip link add "lan$i" type veth peer name eth0 netns "$pid"
  ip link set "lan$i" mtu "$mtu" master br-lan up
  # Over Zenoh no multicast anywhere on this LAN: only the router's address reaches the others.
  multicast=on
  [ "$middleware" = zenoh ] && multicast=off
  nsenter -t "$pid" -n sh -c "
    ip link set lo up
    ip addr add 10.77.0.$i/24 dev eth0
    ip link set eth0 mtu $mtu multicast $multicast up"
  [ "$multicast" = on ] && nsenter -t "$pid" -n ip route add 224.0.0.0/4 dev eth0
  echo "host $i: $(nsenter -t "$pid" -n ip -brief addr show eth0)" >>"$out/hosts.txt"
done

mw_env=()
if [ "$middleware" = zenoh ]; then
  router=tcp/10.77.0.1:7447
  peer="$here/../tests/interop/zenoh_peer.py"
  nsenter -t "${holders[0]}" -n "${ZENOH_PYTHON:-python3}" "$peer" router "$router" \
    >"$out/router.log" 2>&1 &
  nodes+=($!)
  for _ in $(seq 100); do grep -q "^router" "$out/router.log" && break; sleep 0.1; done
  grep -q "^router" "$out/router.log" || { cat "$out/router.log" >&2; exit 1; }
  mw_env=(RMW_IMPLEMENTATION=rmw_zenoh_cpp "ZENOH_CONFIG_OVERRIDE=mode=\"client\";connect/endpoints=[\"$router\"]")
  nsenter -t "${holders[2]}" -n "${ZENOH_PYTHON:-python3}" "$peer" listen "$router" \
    "$(( seconds / 2 ))" "$out/listener.json" >"$out/listener.log" 2>&1 &
  nodes+=($!)
fi

on_host() {
  local host="$1" name="$2"
  shift 2
  nsenter -t "${holders[$((host - 1))]}" -n env CARTPOLE_IN_NETNS=1 "${mw_env[@]}" \
    "$bin" --log info "$@" >"$out/$name.json" 2>"$out/$name.log" &
  nodes+=($!)
}
on_host 2 estimator node estimator --image-reliability reliable ${EST_FLAGS:-}
on_host 3 controller node controller
on_host 1 sim node camera-sim --duration "$seconds" "$@"
# The sim ends by itself after SECONDS; then the others are stopped (Ctrl-C) by cleanup.
wait "${nodes[-1]}"
sleep 1
