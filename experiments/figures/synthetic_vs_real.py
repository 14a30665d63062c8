"""Figure: real frames of the platform beside synthetic frames, and a labelled synthetic frame.

    python experiments/figures/synthetic_vs_real.py [--shared ../shared] [--out docs/]

Takes ~5 s.  Writes docs/synthetic_vs_real.jpg (top: ../shared/real/sample1-4.jpg; bottom: four
synthetic frames, seeds 0-3, 1-7 robots) and docs/synthetic_labels.jpg (keypoints, skeleton and
boxes drawn from the labels, in the colours of ../shared/real/label_example.jpg).
"""

from __future__ import annotations

import argparse
from pathlib import Path

import cv2
import numpy as np


def synthetic_frame(seed: int, n_robots: int, steps: int = 150):
    """One labelled synthetic frame: (image (480, 752, 3) BGR, annotations)."""
    from fishjax.data.synth import render_labelled, simulate
    from fishjax.render.scene import make_scene

    ss = np.random.SeedSequence(seed)
    geom = simulate(ss, np.array([n_robots]), steps, lambda t: t == steps - 1, 7)[0][steps - 1]
    scene = make_scene(np.random.default_rng(seed), 7)
    return render_labelled(scene, steps - 1, geom, np.arange(7) < n_robots, np.arange(7))


def draw_labels(img, anns):
    """Overlay like label_example.jpg: red head, green head->body, blue body->tail, white box."""
    out = img.copy()
    for a in anns:
        kp = np.array(a["keypoints"]).reshape(3, 3)
        p = np.round(kp[:, :2]).astype(int)
        x, y, w, h = np.round(a["bbox"]).astype(int)
        cv2.rectangle(out, (x, y), (x + w, y + h), (255, 255, 255), 2)
        cv2.line(out, tuple(p[0]), tuple(p[1]), (0, 255, 0), 2, cv2.LINE_AA)
        cv2.line(out, tuple(p[1]), tuple(p[2]), (255, 0, 0), 2, cv2.LINE_AA)
        cv2.circle(out, tuple(p[0]), 3, (0, 0, 255), -1, cv2.LINE_AA)
        for j in range(3):
            if kp[j, 2] == 0:
                cv2.drawMarker(out, tuple(p[j]), (0, 255, 255), cv2.MARKER_TILTED_CROSS, 8, 1)
    return out


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--shared", default=str(Path(__file__).resolve().parents[3] / "shared"))
    ap.add_argument("--out", default=str(Path(__file__).resolve().parents[2] / "docs"))
    args = ap.parse_args()
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    real = [cv2.resize(cv2.imread(str(Path(args.shared) / "real" / f"sample{i}.jpg")), (752, 480)) for i in range(1, 5)]
    synth = [synthetic_frame(seed, n) for seed, n in zip(range(4), (5, 7, 3, 5))]

    def label(img, text):
        img = img.copy()
        cv2.putText(img, text, (10, 470), cv2.FONT_HERSHEY_SIMPLEX, 0.6, (0, 0, 0), 3, cv2.LINE_AA)
        cv2.putText(img, text, (10, 470), cv2.FONT_HERSHEY_SIMPLEX, 0.6, (255, 255, 255), 1, cv2.LINE_AA)
        return img

    top = np.concatenate([label(r, f"real sample{i + 1}") for i, r in enumerate(real)], axis=1)
    bottom = np.concatenate([label(s[0], f"synthetic seed {i}") for i, s in enumerate(synth)], axis=1)
    grid = np.concatenate([top, bottom], axis=0)
    q = [cv2.IMWRITE_JPEG_QUALITY, 88]
    cv2.imwrite(
        str(out / "synthetic_vs_real.jpg"), cv2.resize(grid, None, fx=0.6, fy=0.6, interpolation=cv2.INTER_AREA), q
    )
    cv2.imwrite(str(out / "synthetic_labels.jpg"), draw_labels(*synth[1]), q)
    cv2.imwrite(str(out / "synthetic_frame.jpg"), synth[0][0], [cv2.IMWRITE_JPEG_QUALITY, 90])
    print(f"wrote {out / 'synthetic_vs_real.jpg'}, {out / 'synthetic_labels.jpg'}, {out / 'synthetic_frame.jpg'}")


if __name__ == "__main__":
    main()
