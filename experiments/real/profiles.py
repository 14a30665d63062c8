"""Straightened robots: each labelled robot resampled along its head-body-tail polyline, so real and
synthetic robots can be compared where the keypoints sit.

    python experiments/real/profiles.py [--synth data/synth_diag/testing/testImages.json]

A robot is resampled on a grid of u (arc-length fraction of the labelled polyline, -0.2 .. 1.2, head
= 0, tail = 1) by lateral offset (px, -16 .. 16).  "Redness" R - B separates every robot colour from
the blue water; the profiles are its median along the midline and the hull's width (pixels across
where redness is over half its midline value), per u.  Prints the table and writes
experiments/real/results/profiles.json and experiments/real/profiles.png.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import cv2
import numpy as np

ROOT = Path(__file__).resolve().parents[2]
REAL = ROOT.parent / "shared" / "real" / "samples.json"
U = np.linspace(-0.2, 1.2, 141)  # along the polyline, fraction of its length
LAT = np.arange(-16, 16.5, 0.5)  # across, px


def polyline_frame(kps: np.ndarray, u: np.ndarray):
    """Points and unit normals on the head-body-tail polyline at arc fractions u (extrapolated).

    kps: (3, 2) px; u: (n,). Returns (points (n, 2), normals (n, 2), length px)."""
    seg = np.diff(kps, axis=0)
    seg_len = np.linalg.norm(seg, axis=1)
    total = seg_len.sum()
    s = u * total
    on_first = s < seg_len[0]
    d0, d1 = seg[0] / seg_len[0], seg[1] / seg_len[1]
    p = np.where(on_first[:, None], kps[0] + s[:, None] * d0, kps[1] + (s - seg_len[0])[:, None] * d1)
    d = np.where(on_first[:, None], d0, d1)
    n = np.stack([-d[:, 1], d[:, 0]], axis=1)
    return p.astype(np.float32), n.astype(np.float32), float(total)


def straighten(img: np.ndarray, kps: np.ndarray) -> np.ndarray:
    """(H, W, 3) uint8 image, (3, 2) keypoints -> (len(LAT), len(U), 3) float32 resampled robot."""
    p, n, _ = polyline_frame(kps, U)
    xy = p[None, :, :] + LAT[:, None, None].astype(np.float32) * n[None, :, :]
    return cv2.remap(img, xy[..., 0], xy[..., 1], cv2.INTER_LINEAR, borderMode=cv2.BORDER_REFLECT).astype(np.float32)


def robots(json_path: Path, limit: int | None = None, apart_only: bool = True):
    """Yield (file, keypoints (3, 2), straightened crop) for fully visible robots of a COCO json."""
    d = json.loads(json_path.read_text())
    files = {im["id"]: im["file_name"] for im in d["images"]}
    by_image: dict = {}
    for a in d["annotations"]:
        by_image.setdefault(a["image_id"], []).append(np.array(a["keypoints"], np.float32).reshape(3, 3))
    count = 0
    for image_id, anns in by_image.items():
        path = json_path.parent / files[image_id]
        if not path.exists():
            path = json_path.parent / json_path.stem / Path(files[image_id]).name
        img = cv2.imread(str(path))
        for i, k in enumerate(anns):
            if (k[:, 2] < 2).any():
                continue
            if apart_only and any(
                np.min(np.linalg.norm(k[:, None, :2] - o[None, :, :2], axis=-1)) < 30
                for j, o in enumerate(anns)
                if j != i
            ):
                continue
            yield path.name, k[:, :2], straighten(img, k[:, :2])
            count += 1
            if limit and count >= limit:
                return


def profile(crop: np.ndarray) -> dict:
    """Midline redness, brightness and hull width per u of one straightened robot."""
    red = crop[..., 2] - crop[..., 0]  # R - B
    mid = np.abs(LAT) <= 2
    red_mid = np.median(red[mid], axis=0)
    water = np.median(red[np.abs(LAT) >= 14])
    hull = np.median(red_mid[(U > 0.1) & (U < 0.5)])
    half = water + 0.5 * (hull - water)
    width = (red > half).sum(axis=0) * (LAT[1] - LAT[0])
    bright = np.median(crop[mid].mean(-1), axis=0)
    rel = (red_mid - water) / max(hull - water, 1e-6)
    return {"red_rel": rel, "width_px": width, "bright": bright}


def ends(rel: np.ndarray, level: float = 0.5) -> tuple[float, float]:
    """First u from the front and last u at the back where relative redness exceeds `level`."""
    on = np.nonzero(rel > level)[0]
    return float(U[on[0]]), float(U[on[-1]])


def summarise(json_path: Path, limit=None) -> dict:
    profs, names, lengths = [], [], []
    for name, k, crop in robots(json_path, limit):
        profs.append(profile(crop))
        names.append(name)
        lengths.append(polyline_frame(k, U)[2])
    stack = {key: np.stack([p[key] for p in profs]) for key in profs[0]}
    front, back = zip(*[ends(r) for r in stack["red_rel"]])
    return {
        "robots": len(profs),
        "length_px": float(np.median(lengths)),
        "median": {k: np.median(v, 0).tolist() for k, v in stack.items()},
        "front_end_u": float(np.median(front)),
        "back_end_u": float(np.median(back)),
        "back_end_u_iqr": [float(np.percentile(back, 25)), float(np.percentile(back, 75))],
    }


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--synth", default=str(ROOT / "data/synth_diag/testing/testImages.json"))
    ap.add_argument("--out", default=str(ROOT / "experiments/real/results/profiles.json"))
    args = ap.parse_args(argv)
    out = {"real": summarise(REAL), "synthetic": summarise(Path(args.synth), limit=60)}
    at = [0.0, 0.1, 0.2, 0.3, 0.4, 0.5, 0.55, 0.6, 0.7, 0.8, 0.9, 1.0, 1.05, 1.1]
    idx = [int(np.argmin(np.abs(U - a))) for a in at]
    print("u            " + " ".join(f"{a:5.2f}" for a in at))
    for kind in ("real", "synthetic"):
        m = out[kind]["median"]
        print(f"{kind:9s} red " + " ".join(f"{m['red_rel'][i]:5.2f}" for i in idx))
        print(f"{kind:9s} wid " + " ".join(f"{m['width_px'][i]:5.1f}" for i in idx))
        print(f"{kind:9s} bri " + " ".join(f"{m['bright'][i]:5.0f}" for i in idx))
        print(
            f"  {out[kind]['robots']} robots, length {out[kind]['length_px']:.1f} px, colour from u="
            f"{out[kind]['front_end_u']:.3f} to {out[kind]['back_end_u']:.3f} {out[kind]['back_end_u_iqr']}"
        )
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    Path(args.out).write_text(json.dumps(out, indent=1))


if __name__ == "__main__":
    main()
