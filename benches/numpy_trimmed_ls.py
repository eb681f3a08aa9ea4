#!/usr/bin/env python3
"""The speed bar's reference: a vectorised numpy trimmed least squares on a session.

The bar: `robust` is at least 50x faster than "a vectorised numpy trimmed-LS on the
same stack". This is that reference, written the way one would in numpy: every
frame over its light's RGB intensity, BT.601 grey (float32), per pixel the lights
sorted by grey, the darkest quarter (shadows) and the brightest tenth (highlights)
dropped, and the normal equations of the rest formed for all pixels at once as two
matrix products and solved in one batched call.
Loading the PNGs (and taking the dark frame off) is not timed; the solve is, best of --repeat runs.

    pip install numpy pypng
    rgbn sim --out S
    python3 benches/numpy_trimmed_ls.py S --repeat 3
    rgbn solve S --lights S/truth/lights.json --json   # ns_per_sample on the same stack

It prints one JSON object: ns per pixel-light sample, and the mean angular error
against S/truth/normals.png over S/truth/mask.png when they are there.
"""

import argparse
import json
import os
import sys
import time

import numpy as np
import png

LUMA = np.array([0.2989, 0.5870, 0.1140])
DROP_DARK = 0.25
DROP_BRIGHT = 0.10


def read_png(path):
    w, h, rows, info = png.Reader(filename=path).asDirect()
    planes = info["planes"]
    a = np.vstack([np.asarray(r, dtype=np.uint16) for r in rows]).reshape(h, w, planes)
    return a, info["bitdepth"]


def load(session):
    # The simulator's true lights, else the session's calibrated ones.
    path = os.path.join(session, "truth", "lights.json")
    if not os.path.exists(path):
        path = os.path.join(session, "lights.json")
    with open(path) as f:
        lights = json.load(f)["lights"]
    frames = []
    for light in lights:
        a, depth = read_png(os.path.join(session, light["file"]))
        frames.append(a)
    stack = np.stack(frames)  # K x H x W x 3, native u16
    dark = os.path.join(session, "dark.png")
    if os.path.exists(dark):
        d, _ = read_png(dark)
        stack = np.where(stack > d, stack - d, 0).astype(np.uint16)
    dirs = np.array([light["direction"] for light in lights], dtype=np.float64)
    intensity = np.array([light["intensity"] for light in lights], dtype=np.float64)
    return stack, depth, dirs, intensity


def trimmed_ls(stack, full_scale, dirs, intensity):
    k, h, w, _ = stack.shape
    # Grey of x/(65535 e) per light, pixels x lights, in float32 (as the solver).
    gain = (LUMA[None, :] / intensity / full_scale).astype(np.float32)  # K x 3
    x = stack.reshape(k, h * w, 3).astype(np.float32)
    grey = np.matmul(x, gain[:, :, None])[..., 0].T  # P x K
    order = np.argsort(grey, axis=1)
    lo, hi = int(round(DROP_DARK * k)), k - int(round(DROP_BRIGHT * k))
    keep = np.zeros(grey.shape, dtype=np.float32)
    np.put_along_axis(keep, order[:, lo:hi], 1.0, axis=1)
    # The normal equations of every pixel as two matrix products (BLAS): the kept
    # lights' outer products, and the kept grey against the directions.
    outer = np.einsum("ki,kj->kij", dirs, dirs).reshape(k, 9).astype(np.float32)
    a = (keep @ outer).reshape(-1, 3, 3).astype(np.float64)
    b = ((keep * grey) @ dirs.astype(np.float32)).astype(np.float64)
    ok = np.abs(np.linalg.det(a)) > 1e-9
    a[~ok] = np.eye(3)
    n = np.linalg.solve(a, b[..., None])[..., 0]
    n[~ok] = 0.0
    norm = np.linalg.norm(n, axis=1, keepdims=True)
    return np.where(norm > 0, n / np.maximum(norm, 1e-12), 0.0).reshape(h, w, 3)


def mean_error_deg(session, normals):
    npath = os.path.join(session, "truth", "normals.png")
    mpath = os.path.join(session, "truth", "mask.png")
    if not (os.path.exists(npath) and os.path.exists(mpath)):
        return None
    t, depth = read_png(npath)
    truth = t[..., :3].astype(np.float64) / (2**depth - 1) * 2 - 1
    truth /= np.maximum(np.linalg.norm(truth, axis=2, keepdims=True), 1e-12)
    mask, _ = read_png(mpath)
    inside = mask[..., 0] > 0
    cos = np.clip(np.sum(truth * normals, axis=2), -1, 1)
    return float(np.degrees(np.arccos(cos[inside])).mean())


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("session")
    ap.add_argument("--repeat", type=int, default=3)
    args = ap.parse_args()
    try:
        stack, depth, dirs, intensity = load(args.session)
    except (OSError, KeyError, ValueError) as e:
        sys.exit(f"numpy_trimmed_ls: cannot read {args.session}: {e}")
    full_scale = float(2**depth - 1)
    best = float("inf")
    for _ in range(max(args.repeat, 1)):
        t0 = time.perf_counter()
        normals = trimmed_ls(stack, full_scale, dirs, intensity)
        best = min(best, time.perf_counter() - t0)
    k, h, w, _ = stack.shape
    samples = k * h * w
    print(json.dumps({
        "reference": "numpy trimmed least squares",
        "numpy": np.__version__,
        "lights": k,
        "width": w,
        "height": h,
        "solve_s": best,
        "ns_per_sample": best / samples * 1e9,
        "normal_mae_deg": mean_error_deg(args.session, normals),
    }))


if __name__ == "__main__":
    main()
