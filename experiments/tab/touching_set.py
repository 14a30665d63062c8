"""Build a training set with touching robots oversampled: every still of BASE plus the stills of EXTRA
where two robots touch (the `touching_images` rule of evaluate.py: midlines within 14 px).

    fishjax synth --out data/synth_tab103 --seed 103 --train-images 3000 --test-images 0 --train-frames 0 --test-frames 0
    python experiments/tab/touching_set.py --base data/synth_tab --extra data/synth_tab103 --out data/synth_tab_touch

The output is a dataset in the Robotic-Fish-Pose-Dataset layout: training/trainImages.json with image
and annotation ids renumbered and file names prefixed by their source (<source>_<name>.jpg, symlinks
into the sources' image folders), and testing/ linked to BASE's (or to that of the `--testing` dataset).  Seeds 100 + 103 give 3000 + 1158
stills, 56 % of them with touching robots (40 % in seed 100 alone).
"""

from __future__ import annotations

import argparse
import json
import os
from pathlib import Path

from evaluate import touching_images  # experiments/tab/evaluate.py


def merge(sources: list[tuple[Path, set | None]], out: Path) -> dict:
    """sources: [(dataset root, image ids to take or None for all)] -> counts; writes out/training."""
    images, annotations, categories = [], [], None
    img_dir = out / "training" / "trainImages"
    img_dir.mkdir(parents=True, exist_ok=True)
    for root, keep in sources:
        data = json.loads((root / "training" / "trainImages.json").read_text())
        categories = categories or data["categories"]
        new_id = {}
        for im in data["images"]:
            if keep is not None and im["id"] not in keep:
                continue
            new_id[im["id"]] = len(images) + 1
            name = f"{root.name}_{im['file_name']}"
            link = img_dir / name
            if not link.exists():
                os.symlink((root / "training" / "trainImages" / im["file_name"]).resolve(), link)
            images.append({**im, "id": new_id[im["id"]], "file_name": name})
        for a in data["annotations"]:
            if a["image_id"] in new_id:
                annotations.append({**a, "id": len(annotations) + 1, "image_id": new_id[a["image_id"]]})
    (out / "training" / "trainImages.json").write_text(
        json.dumps(
            {
                "info": {"description": "touching-oversampled union: " + ", ".join(str(r) for r, _ in sources)},
                "images": images,
                "annotations": annotations,
                "categories": categories,
            }
        )
    )
    return {"images": len(images), "annotations": len(annotations)}


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--base", required=True)
    p.add_argument("--extra", required=True, nargs="+")
    p.add_argument("--out", required=True)
    p.add_argument("--testing", default=None, help="the dataset whose testing/ it links (default: BASE)")
    args = p.parse_args()
    from fishjax.data import load_split

    out = Path(args.out)
    sources = [(Path(args.base).absolute(), None)]
    for e in args.extra:
        touch = touching_images(load_split(e, "trainImages"))
        sources.append((Path(e).absolute(), touch))
    counts = merge(sources, out)
    test = out / "testing"
    if not test.exists():
        os.symlink((Path(args.testing or args.base) / "testing").resolve(), test)
    merged = load_split(out, "trainImages")
    counts["touching"] = len(touching_images(merged))
    print(json.dumps(counts))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
