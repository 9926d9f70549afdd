"""Watches every UDP datagram on the loopback interface of the network namespace it runs in (an
AF_PACKET socket: what tcpdump sees) and counts those that carry the pipeline's data in the
clear: a run of white pixels (a camera frame's background) or the CDR of a header whose
frame_id is "cartpole" (every state, action and frame). Stdlib only; needs CAP_NET_RAW (root in
the test's namespace). Writes one JSON object to --out on SIGTERM/SIGINT or after --seconds, and
touches --ready once it listens.
"""
import argparse
import json
import signal
import socket
import struct
import time
from pathlib import Path

ETH_P_ALL = 0x0003
WHITE_RUN = b"\xff" * 96
FRAME_ID = struct.pack("<I", 9) + b"cartpole\x00"

p = argparse.ArgumentParser()
p.add_argument("--out", required=True)
p.add_argument("--ready", required=True)
p.add_argument("--seconds", type=float, default=300.0)
args = p.parse_args()

s = socket.socket(socket.AF_PACKET, socket.SOCK_RAW, socket.htons(ETH_P_ALL))
s.bind(("lo", 0))
s.settimeout(0.2)
Path(args.ready).touch()

seen = {"datagrams": 0, "bytes": 0, "rtps": 0, "white_pixels": 0, "frame_ids": 0}
stop = False


def on_signal(*_):
    global stop
    stop = True


signal.signal(signal.SIGTERM, on_signal)
signal.signal(signal.SIGINT, on_signal)
end = time.monotonic() + args.seconds
while not stop and time.monotonic() < end:
    try:
        frame, (_, _, pkttype, _, _) = s.recvfrom(65536)
    except socket.timeout:
        continue
    # Loopback shows each datagram twice (outgoing and incoming): count it once.
    if pkttype == socket.PACKET_OUTGOING or len(frame) < 14 + 20 + 8:
        continue
    if struct.unpack("!H", frame[12:14])[0] != 0x0800:  # IPv4 only (DDS here)
        continue
    ihl = (frame[14] & 0x0F) * 4
    if frame[14 + 9] != 17:  # UDP
        continue
    payload = frame[14 + ihl + 8:]
    seen["datagrams"] += 1
    seen["bytes"] += len(payload)
    seen["rtps"] += payload[:4] == b"RTPS"
    seen["white_pixels"] += WHITE_RUN in payload
    seen["frame_ids"] += FRAME_ID in payload
Path(args.out).write_text(json.dumps(seen) + "\n")
