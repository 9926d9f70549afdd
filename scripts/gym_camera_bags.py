#!/usr/bin/env python3
"""Episodes rendered by gymnasium (not our renderer), seen through cameras drawn from the
randomisation ranges, written as bags for `cartpole calibrate` and `cartpole estimate --bag`.

The camera is applied here, independently of the Rust camera model, to gymnasium's 600x400
rgb_array frames: the white wall keyed out for a random solid, gradient or checker wall (kept
60 RGB apart from the cart and the pole), then pose (offset, zoom about the centre, roll) by an
affine warp, light (gain, per-channel balance, offset), Gaussian blur (Pillow's), sensor noise
and JPEG (Pillow's).

For each camera it writes two rosbag2 (MCAP) directories, `cam_K/calibration` (--cal-seconds of
frames at 30 Hz) and `cam_K/evaluation` (--eval-episodes episodes), each with
/camera/image_raw (sensor_msgs/Image rgb8), /rig/applied_action and /rig/encoders (the true
state, stamped with its frame), and `cam_K/camera.json`, the drawn camera.

Episodes: random actions, half from gymnasium's own reset and half from a targeted start
(x in +-1.5, x_dot +-3, theta +-0.18, theta_dot +-2.5, as `cartpole collect`), so that the cart
travels and the states cover the ranges the RMSE % is taken over.

Run in a scratch venv (not committed):
    python3 -m venv /tmp/gymvenv
    /tmp/gymvenv/bin/pip install gymnasium pygame numpy pillow rosbags==0.11.9
    /tmp/gymvenv/bin/python scripts/gym_camera_bags.py --out /tmp/gymcams --cameras 8
"""
import argparse
import io
import json
import math
import pathlib
import sys

import gymnasium as gym
import numpy as np
from PIL import Image as PILImage
from PIL import ImageFilter
from rosbags.rosbag2 import StoragePlugin, Writer
from rosbags.typesys import Stores, get_types_from_msg, get_typestore

CART, POLE = np.array([0, 0, 0]), np.array([202, 152, 101])
FLOOR = 60.0
# The ranges (docs/cameras/randomize.toml).
RANGES = dict(offset_x_px=(-24, 24), offset_y_px=(-24, 24), zoom=(0.9, 1.1), roll_deg=(-2, 2),
              gain=(0.7, 1.3), balance=0.1, light_offset=(-10, 10), blur=(0.0, 1.5),
              noise=(0.0, 8.0), jpeg_share=0.5, jpeg_quality=(50, 95), random_background=0.8)


def contrasting(rng):
    while True:
        c = rng.integers(0, 256, 3)
        if min(np.linalg.norm(c - CART), np.linalg.norm(c - POLE)) >= FLOOR:
            return c


def draw_camera(rng):
    u = lambda lo_hi: float(rng.uniform(*lo_hi))
    r = RANGES
    cam = dict(offset_x_px=u(r["offset_x_px"]), offset_y_px=u(r["offset_y_px"]), zoom=u(r["zoom"]),
               roll_deg=u(r["roll_deg"]), gain=u(r["gain"]),
               balance=[float(1 + rng.uniform(-r["balance"], r["balance"])) for _ in range(3)],
               light_offset=u(r["light_offset"]), blur_sigma_px=u(r["blur"]), noise_sigma=u(r["noise"]),
               jpeg_quality=int(rng.integers(r["jpeg_quality"][0], r["jpeg_quality"][1] + 1))
               if rng.random() < r["jpeg_share"] else None)
    if rng.random() < r["random_background"]:
        kind = ["solid", "gradient", "texture"][int(rng.integers(0, 3))]
        cam["background"] = dict(kind=kind, a=contrasting(rng).tolist(), b=contrasting(rng).tolist(),
                                 cell_px=int(rng.integers(12, 48)))
    else:
        cam["background"] = dict(kind="white")
    return cam


def wall(bg, h, w):
    if bg["kind"] == "white":
        return np.full((h, w, 3), 255.0)
    a, b = np.array(bg["a"], float), np.array(bg["b"], float)
    if bg["kind"] == "solid":
        return np.broadcast_to(a, (h, w, 3)).copy()
    if bg["kind"] == "gradient":
        t = np.linspace(0, 1, h)[:, None, None]
        return np.broadcast_to(a * (1 - t) + b * t, (h, w, 3)).copy()
    yy, xx = np.mgrid[0:h, 0:w]
    checker = ((yy // bg["cell_px"] + xx // bg["cell_px"]) % 2)[..., None]
    return np.where(checker == 0, a, b)


# gymnasium's scene colours on its white wall: cart and track line, pole, axle.
SCENE = np.array([CART, POLE, [129, 132, 203]], np.float32)
# A pixel farther than this (RGB) from every white-to-colour line is a mix of two colours
# (the pole over the cart), with no white in it.
UNMIX_RESIDUAL = 20.0


def white_share(img):
    """Per pixel (H x W x 1), its share of white: the mix with the scene colour it fits best."""
    lack = 255.0 - img  # distance below white, per channel
    best_share = np.ones(img.shape[:2] + (1,), np.float32)
    best_residual = np.full(img.shape[:2] + (1,), np.inf, np.float32)
    for colour in SCENE:
        u = 255.0 - colour
        a = np.clip((lack @ u)[..., None] / float(u @ u), 0.0, 1.0)  # share of the colour
        residual = np.linalg.norm(lack - a * u, axis=-1, keepdims=True)
        better = residual < best_residual
        best_share = np.where(better, 1.0 - a, best_share)
        best_residual = np.where(better, residual, best_residual)
    return np.where(best_residual <= UNMIX_RESIDUAL, best_share, 0.0).astype(np.float32)


def through(frame, cam, rng, wall_rgb):
    """gymnasium's frame (H x W x 3 u8) as this camera sees it; `wall_rgb` its wall (float32)."""
    h, w, _ = frame.shape
    # Where each output pixel comes from: inverse of (rotate by roll, zoom about the centre,
    # then shift), sampled bilinearly; outside the frame is wall.
    cx, cy = w / 2, h / 2
    z, a = cam["zoom"], math.radians(cam["roll_deg"])
    # Image rows grow downward: a counter-clockwise roll on screen is -a in these coordinates.
    c, s = math.cos(-a), math.sin(-a)
    # out = R z (src - centre) + centre + shift  =>  src = R^T (out - centre - shift) / z + centre
    m = np.array([[c, s], [-s, c]]) / z
    off = -m @ np.array([cx + cam["offset_x_px"], cy + cam["offset_y_px"]]) + np.array([cx, cy])
    warp = (m[0, 0], m[0, 1], off[0], m[1, 0], m[1, 1], off[1])
    moved = np.asarray(PILImage.fromarray(frame).transform(
        (w, h), PILImage.AFFINE, warp, PILImage.BILINEAR, fillcolor=(255, 255, 255)), dtype=np.float32)
    # Key the white wall out. An anti-aliased (or warped) edge pixel is a mix of white and one
    # of the scene's colours: its share of white is taken from the colour it fits best, so the
    # edge becomes the same mix with the new wall, as a real camera sees it. (Keying by
    # whiteness alone left half-covered pixels a mix with white, which on a mid-grey wall reads
    # as wall: the cart came out ~0.8 px narrower, and calibrations from frames 1.6 % short.)
    whiteness = white_share(moved)
    out = moved * (1 - whiteness) + wall_rgb * whiteness
    out = out * (cam["gain"] * np.array(cam["balance"], np.float32)) + cam["light_offset"]
    img = PILImage.fromarray(np.clip(np.round(out), 0, 255).astype(np.uint8))
    sigma = cam["blur_sigma_px"] * (w / 600 + h / 400) / 2
    if sigma >= 0.05:
        # Pillow's Gaussian blur (its radius is the standard deviation).
        img = img.filter(ImageFilter.GaussianBlur(sigma))
    out = np.asarray(img)
    if cam["noise_sigma"] > 0:
        noise = rng.standard_normal(out.shape, dtype=np.float32) * cam["noise_sigma"]
        out = np.clip(np.round(out + noise), 0, 255).astype(np.uint8)
    if cam["jpeg_quality"]:
        buf = io.BytesIO()
        PILImage.fromarray(out).save(buf, format="JPEG", quality=cam["jpeg_quality"])
        out = np.asarray(PILImage.open(io.BytesIO(buf.getvalue())).convert("RGB"))
    return out


def episodes(env, rng, want_frames=None, want_episodes=None):
    """Yields (episode, step, state, frame, action) of random-action episodes."""
    ep = 0
    frames = 0
    while (want_frames is None or frames < want_frames) and (want_episodes is None or ep < want_episodes):
        env.reset(seed=int(rng.integers(0, 2**31)))
        if ep % 2 == 1:
            env.unwrapped.state = rng.uniform([-1.5, -3, -0.18, -2.5], [1.5, 3, 0.18, 2.5])
        step, done = 0, False
        while not done and step < 500:
            state = np.array(env.unwrapped.state, dtype=float)
            frame = env.render()
            action = int(rng.integers(0, 2))
            yield ep, step, state, frame, action
            frames += 1
            if want_frames is not None and frames >= want_frames:
                return
            _, _, term, trunc, _ = env.step(action)
            done = term or trunc
            step += 1
        ep += 1


def write_bag(path, store, env, cam, rng, **want):
    types = store.types
    Image, Header, Time = (types[n] for n in ("sensor_msgs/msg/Image", "std_msgs/msg/Header",
                                              "builtin_interfaces/msg/Time"))
    Action, State = types["cartpole_msgs/msg/CartPoleAction"], types["cartpole_msgs/msg/CartPoleState"]
    n = 0
    t0 = 1_700_000_000 * 10**9
    with Writer(path, version=9, storage_plugin=StoragePlugin.MCAP) as w:
        c_img = w.add_connection("/camera/image_raw", Image.__msgtype__, typestore=store)
        c_act = w.add_connection("/rig/applied_action", Action.__msgtype__, typestore=store)
        c_enc = w.add_connection("/rig/encoders", State.__msgtype__, typestore=store)
        wall_rgb = None
        for ep, step, s, frame, action in episodes(env, rng, **want):
            if wall_rgb is None:
                wall_rgb = wall(cam["background"], *frame.shape[:2]).astype(np.float32)
            t = t0 + n * 33_333_333
            stamp = Time(sec=t // 10**9, nanosec=t % 10**9)
            img = through(frame, cam, rng, wall_rgb)
            h, wd, _ = img.shape
            w.write(c_img, t, store.serialize_cdr(Image(
                header=Header(stamp=stamp, frame_id="camera"), height=h, width=wd, encoding="rgb8",
                is_bigendian=0, step=wd * 3, data=img.reshape(-1)), Image.__msgtype__))
            w.write(c_enc, t + 1000, store.serialize_cdr(State(
                header=Header(stamp=stamp, frame_id="encoders"), step=step, episode=ep, x=s[0],
                x_dot=s[1], theta=s[2], theta_dot=s[3], covariance=np.zeros(16)), State.__msgtype__))
            w.write(c_act, t + 2000, store.serialize_cdr(Action(
                header=Header(stamp=stamp, frame_id="actuator"), step=step, episode=ep, action=action),
                Action.__msgtype__))
            n += 1
    return n


def main():
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--out", required=True, type=pathlib.Path)
    p.add_argument("--cameras", type=int, default=8)
    p.add_argument("--seed", type=int, default=7)
    p.add_argument("--cal-seconds", type=float, default=10.0)
    p.add_argument("--eval-episodes", type=int, default=60)
    p.add_argument("--clean", action="store_true", help="gymnasium's own camera only (camera 0 as rendered)")
    a = p.parse_args()
    repo = pathlib.Path(__file__).resolve().parent.parent
    store = get_typestore(Stores.ROS2_JAZZY)
    types = {}
    for name in ("CartPoleState", "CartPoleAction"):
        types.update(get_types_from_msg((repo / "msgs/msg" / f"{name}.msg").read_text(),
                                        f"cartpole_msgs/msg/{name}"))
    store.register(types)
    env = gym.make("CartPole-v1", render_mode="rgb_array")
    rng = np.random.default_rng(a.seed)
    for k in range(a.cameras):
        cam = draw_camera(rng)
        if a.clean:
            cam = dict(offset_x_px=0, offset_y_px=0, zoom=1, roll_deg=0, gain=1, balance=[1, 1, 1],
                       light_offset=0, blur_sigma_px=0, noise_sigma=0, jpeg_quality=None,
                       background=dict(kind="white"))
        d = a.out / f"cam_{k}"
        d.mkdir(parents=True, exist_ok=True)
        (d / "camera.json").write_text(json.dumps(cam, indent=1) + "\n")
        nc = write_bag(d / "calibration", store, env, cam, rng, want_frames=int(a.cal_seconds * 30))
        ne = write_bag(d / "evaluation", store, env, cam, rng, want_episodes=a.eval_episodes)
        print(f"camera {k}: {nc} calibration frames, {ne} evaluation frames, {json.dumps(cam)}",
              file=sys.stderr, flush=True)


if __name__ == "__main__":
    main()
