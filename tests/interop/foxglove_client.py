"""A Foxglove WebSocket client (protocol foxglove.sdk.v1, with the `websockets` package): connects to
`cartpole launch --foxglove`, subscribes to the camera image, camera info, true and estimated state
and latency channels, decodes them (CDR with the advertised ros2msg schemas, via
mcap-ros2-support's dynamic decoder; JSON for latency) and checks their values.

usage: foxglove_client.py PORT  -> prints a JSON summary; exit 1 on a failed check
"""
import asyncio
import json
import struct
import sys

import numpy as np
import websockets
from mcap_ros2._dynamic import generate_dynamic

PORT = int(sys.argv[1])
WANT = ["/cartpole/image_raw", "/cartpole/camera_info", "/cartpole/true_state",
        "/cartpole/estimated_state", "/cartpole/latency"]


async def connect():
    for _ in range(300):
        try:
            return await websockets.connect(f"ws://127.0.0.1:{PORT}", subprotocols=["foxglove.sdk.v1"],
                                            max_size=None)
        except OSError:
            await asyncio.sleep(0.1)
    raise SystemExit("no Foxglove server")


async def main():
    ws = await connect()
    channels, decoders, subs = {}, {}, {}
    got = {}
    images, truths, estimates, latencies = [], {}, {}, []
    server_info = None
    async for frame in ws:
        if isinstance(frame, str):
            msg = json.loads(frame)
            if msg["op"] == "serverInfo":
                server_info = msg
            elif msg["op"] == "advertise":
                new = []
                for ch in msg["channels"]:
                    if ch["topic"] in WANT and ch["topic"] not in channels:
                        channels[ch["topic"]] = ch
                        sid = len(subs) + 1
                        subs[sid] = ch["topic"]
                        new.append({"id": sid, "channelId": ch["id"]})
                        if ch["encoding"] == "cdr":
                            decoders[ch["topic"]] = generate_dynamic(ch["schemaName"], ch["schema"])[ch["schemaName"]]
                if new:
                    await ws.send(json.dumps({"op": "subscribe", "subscriptions": new}))
            continue
        opcode = frame[0]
        if opcode != 1:  # messageData
            continue
        sid, log_time = struct.unpack_from("<IQ", frame, 1)
        payload = frame[13:]
        topic = subs[sid]
        got[topic] = got.get(topic, 0) + 1
        if topic == "/cartpole/latency":
            latencies.append(json.loads(payload)["image_to_action_ms"])
        else:
            m = decoders[topic](payload)
            if topic == "/cartpole/image_raw":
                images.append(m)
            elif topic == "/cartpole/camera_info":
                info = m
            elif topic == "/cartpole/true_state":
                truths[(m.episode, m.step)] = m
                truths[(m.header.stamp.sec, m.header.stamp.nanosec)] = m
            elif topic == "/cartpole/estimated_state":
                estimates[(m.episode, m.step)] = m
        if len(images) >= 20 and len(latencies) >= 20 and len(estimates) >= 20 and "/cartpole/camera_info" in got:
            break
    await ws.close()

    checks = {}
    checks["server speaks foxglove.sdk.v1"] = ws.subprotocol == "foxglove.sdk.v1" and server_info is not None
    checks["cdr channels carry ros2msg schemas"] = all(
        channels[t]["encoding"] == "cdr" and channels[t]["schemaEncoding"] == "ros2msg" for t in WANT[:4])
    fx, cx = info.k[0], info.k[2]
    worst, matched = 0.0, 0
    for img in images:
        s = truths.get((img.header.stamp.sec, img.header.stamp.nanosec))
        if s is None:
            continue
        px = np.frombuffer(bytes(img.data), np.uint8).reshape(img.height, img.step)[:, : img.width * 3]
        px = px.reshape(img.height, img.width, 3)
        row = int(img.height - 90.0 * img.height / 400.0)
        dark = 255.0 - px[row].astype(float).mean(axis=1)
        col = float((dark * (np.arange(img.width) + 0.5)).sum() / dark.sum())
        worst = max(worst, abs(col - (fx * s.x + cx)))
        matched += 1
    checks["images show the cart at the true state's x (within 1 px)"] = matched > 0 and worst < 1.0
    errs = [abs(e.x - truths[k].x) for k, e in estimates.items() if k in truths]
    checks["estimates track the true state"] = len(errs) > 0 and max(errs) < 0.1
    cov = next(iter(estimates.values())).covariance
    checks["estimates carry the EKF covariance"] = all(np.isfinite(cov)) and cov[0] > 0
    checks["latency is a few ms"] = all(0 < v < 100 for v in latencies)
    print(json.dumps({"checks": checks, "messages": got, "cart_column_worst_px": worst,
                      "latency_ms_median": float(np.median(latencies))}))
    sys.exit(0 if all(checks.values()) else 1)


asyncio.run(main())
