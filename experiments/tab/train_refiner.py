"""Train the keypoint refiner (`fishjax.tab.refine`, `fishjax.models.refiner`): a small CNN that
reads a 32x32 native-px patch around each part TAB found and moves the part to where it sees it.

    python experiments/tab/train_refiner.py --data data/synth_tab_touch5 --workdir experiments/tab/runs/refiner

The bundled refiner, with its dataset made on the way: experiments/tab/bundled_refiner.py.

Patches: every visible labelled part of the training stills, 3 times, centred on the label moved
by a random error (`PatchSampling`: sigma 1, 2.5 or 5 px, clipped to 10 px); 8 symmetries of the
square as augmentation.  8000 steps of 256 patches, Adam 2e-3 with warm-up and cosine decay,
L1 on the soft-argmax offset.  Rerunning in the same workdir resumes from its last checkpoint
(every 250 steps) with the same batches.  Results: experiments/tab/README.md, "The refiner".
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from dataclasses import asdict
from pathlib import Path


def main(argv=None) -> int:
    import numpy as np

    from fishjax.data import load_split
    from fishjax.ops.grouping import fit_robot_length
    from fishjax.tab.refine import PatchSampling, RefinerTrainConfig, sample_patches, save_refiner, train_refiner

    ap = argparse.ArgumentParser(
        description=__doc__.split("\n\n")[0], formatter_class=argparse.RawDescriptionHelpFormatter
    )
    ap.add_argument("--data", required=True, help="dataset root with training/trainImages.json")
    ap.add_argument("--workdir", required=True)
    ap.add_argument("--steps", type=int, default=RefinerTrainConfig.steps)
    ap.add_argument("--batch", type=int, default=RefinerTrainConfig.batch)
    ap.add_argument("--lr", type=float, default=RefinerTrainConfig.lr)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--max-images", type=int, default=0, help="use only the first N stills (0: all)")
    a = ap.parse_args(argv)

    cfg = RefinerTrainConfig(steps=a.steps, batch=a.batch, lr=a.lr, seed=a.seed)
    sampling = PatchSampling()
    coco = load_split(a.data, "trainImages")
    samples = coco.samples[: a.max_images] if a.max_images else coco.samples
    t0 = time.time()
    data = sample_patches(samples, sampling, seed=a.seed)  # deterministic: a resumed run cuts the same patches
    print(f"{len(data['kind'])} patches from {len(samples)} stills in {time.time() - t0:.0f} s", file=sys.stderr)
    params = train_refiner(data, cfg, workdir=a.workdir)
    kps = np.concatenate([s.keypoints for s in samples])
    meta = {
        "train": asdict(cfg),
        "sampling": asdict(sampling),
        "data": str(a.data),
        "images": len(samples),
        "patches": int(len(data["kind"])),
        # native px; `Refiner.from_file(robot_length=...)` scales patches for robots of another size
        "robot_length_px": round(fit_robot_length(kps[..., :2], kps[..., 2] > 0), 2),
    }
    out = Path(a.workdir) / "refiner.msgpack"
    save_refiner(params, out, meta)
    print(json.dumps({"weights": str(out), **meta}))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
