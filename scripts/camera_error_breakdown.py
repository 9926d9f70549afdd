#!/usr/bin/env python3
"""Per-camera error breakdown of an estimator on our renderer.

Draws N cameras from issue 24's ranges (docs/cameras/randomize.toml's defaults) without a pose,
as a calibration leaves them: light, balance, blur, noise, JPEG in half, and a random solid,
gradient or checker wall in 80 % (every colour at least 60 from the cart and the pole, as
`CameraRanges::sample`). It writes each as OUT/cam_K.toml, runs `cartpole evaluate-estimator
--episodes EPISODES --seed 1 --camera` on it, and prints the camera and its RMSE % (both kinds of
start pooled by steps). OUT/rows.json gets every row. "pole contrast" is the RGB distance of
the wall from the pole after the light, the smaller one for two colours.

Usage: CARGO_TARGET_DIR=... python3 scripts/camera_error_breakdown.py MODEL_DIR N OUT_DIR [FLAGS]
EPISODES (environment, default 10) sets `--episodes`: the wall is learnt from the first 300
frames, and 10 episodes of each start make only about 320, so give 60 when it is measured.
FLAGS go to `evaluate-estimator` as they are, e.g. `--flatten-wall false` for the frames as the
camera gives them (by default the estimator learns the wall and flattens it, as the node does).
"""
import json, random, subprocess, sys, math, os
model, n, out, flags = sys.argv[1], int(sys.argv[2]), sys.argv[3], sys.argv[4:]
B = os.path.join(os.environ.get("CARGO_TARGET_DIR", os.path.join(os.path.dirname(__file__), "..", "target")), "release", "cartpole")
rng = random.Random(11)
POLE, CART = (202, 152, 101), (0, 0, 0)
dist = lambda a, b: math.dist(a, b)
def colour():
    while True:
        c = tuple(rng.randrange(256) for _ in range(3))
        if dist(c, POLE) >= 60 and dist(c, CART) >= 60:
            return c
rows = []
for k in range(n):
    gain = rng.uniform(0.7, 1.3); off = rng.uniform(-10, 10)
    bal = [rng.uniform(0.9, 1.1) for _ in range(3)]
    blur = rng.uniform(0, 1.5); noise = rng.uniform(0, 8)
    kind = None; bg = (255, 255, 255); lines = []
    if rng.random() < 0.8:
        kind = rng.choice(["solid", "gradient", "texture"])
        a, b = colour(), colour()
        if kind == "solid":
            lines = ['[background]', 'kind = "solid"', f"rgb = {list(a)}"]; bgs = [a]
        elif kind == "gradient":
            lines = ['[background]', 'kind = "gradient"', f"top = {list(a)}", f"bottom = {list(b)}"]; bgs = [a, b]
        else:
            lines = ['[background]', 'kind = "texture"', f"a = {list(a)}", f"b = {list(b)}", f"cell_px = {rng.uniform(8, 64):.1f}"]; bgs = [a, b]
    else:
        bgs = [bg]
    jpeg = rng.randint(50, 95) if rng.random() < 0.5 else None
    light = lambda c: tuple(min(255, max(0, v * gain * bl + off)) for v, bl in zip(c, bal))
    pole_contrast = min(dist(light(x), light(POLE)) for x in bgs)
    toml = [f"blur_sigma_px = {blur:.3f}", f"noise_sigma = {noise:.3f}"] + ([f"jpeg_quality = {jpeg}"] if jpeg else [])
    toml += ["[light]", f"gain = {gain:.4f}", f"offset = {off:.3f}", f"balance = {[round(v, 4) for v in bal]}"] + lines
    path = f"{out}/cam_{k}.toml"
    open(path, "w").write("\n".join(toml) + "\n")
    j = f"{out}/cam_{k}.json"
    r = subprocess.run([B, "--log", "error", "evaluate-estimator", "--model", model, "--episodes", os.environ.get("EPISODES", "10"), "--seed", "1", "--camera", path, "--json", j] + flags, capture_output=True)
    if r.returncode != 0:
        print("cam", k, "failed", r.stderr.decode()[-300:]); continue
    ra = json.load(open(j))["random_action"]
    # both kinds of start pooled by steps
    se = [0.0] * 4; steps = 0
    for part in ra:
        e = part["estimator"]; s = e["steps"]; steps += s
        for i, key in enumerate(["x", "x_dot", "theta", "theta_dot"]):
            se[i] += e["rmse_pct"][key] ** 2 * s
    rm = [math.sqrt(v / steps) for v in se]
    rows.append(dict(k=k, kind=kind or "white", gain=gain, blur=blur, noise=noise, jpeg=jpeg or 0, pole_contrast=pole_contrast, rmse=rm))
    print(f"cam_{k:02d} {kind or 'white':8s} gain {gain:.2f} blur {blur:.2f} noise {noise:.1f} jpeg {jpeg or '-':>3} pole contrast {pole_contrast:5.1f}  RMSE % " + " / ".join(f"{v:.2f}" for v in rm), flush=True)
json.dump(rows, open(f"{out}/rows.json", "w"), indent=1)
