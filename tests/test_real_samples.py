"""The bundled pose estimator on the hand-labelled real frames of ../shared/real: a regression guard.

`fishjax predict` with its defaults, scored by `fishjax eval pose`, on the four real samples (22
robots).  The floors sit below what the bundled weights score (experiments/real/README.md), so the
test fails when a change loses real-frame accuracy; they are not a target to tune to: the labels
are for measuring, nothing is fitted to them.
"""

import json
from pathlib import Path

import pytest

REAL = Path(__file__).resolve().parents[1].parent / "shared" / "real" / "samples.json"

pytestmark = [pytest.mark.slow, pytest.mark.skipif(not REAL.exists(), reason=f"no {REAL} beside the repository")]

# Floors under the bundled models' scores on the samples (TAB + refiner, `fishjax predict`'s default):
# AP 0.680, AP50 0.942, PCK@5 0.938, body / tail -2.2 / +0.4 px along the axis
# (experiments/real/results/diagnosis_bundled_newrefiner.json).  One robot of 22 moves AP50 by ~0.05.
FLOORS = {"AP": 0.60, "AP50": 0.88, "PCK5": 0.88}
MAX_ALONG_PX = 3.0  # median along-axis offset of body and tail


def test_bundled_predict_places_the_parts_of_real_robots(tmp_path, capsys):
    from fishjax.cli import main
    from fishjax.data import load_coco

    out = tmp_path / "p.json"
    assert main(["predict", str(REAL), "--out", str(out)]) in (0, None)
    assert main(["eval", "pose", "--gt", str(REAL), "--pred", str(out), "--json"]) in (0, None)
    scores = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    for key, floor in FLOORS.items():
        assert scores[key] >= floor, f"{key} {scores[key]:.3f} on the real samples, floor {floor}"

    # The systematic error the synthetic-only model had: body and tail placed short along the axis.
    import numpy as np

    from fishjax.eval.pose import match_image

    coco = load_coco(REAL)
    preds = json.loads(out.read_text())
    along = []
    for s in coco.samples:
        p = np.array([r["keypoints"] for r in preds if str(r["image_id"]) == str(s.image_id)]).reshape(-1, 3, 3)
        gi, pi = match_image(p, s.keypoints)
        gt, pr = s.keypoints[gi, :, :2], p[pi, :, :2]
        axis = gt[:, 2] - gt[:, 0]
        axis /= np.linalg.norm(axis, axis=-1, keepdims=True)
        along.append(((pr - gt)[:, 1:] * axis[:, None]).sum(-1))  # (k, 2) body, tail; + = towards the tail
    along = np.concatenate(along)
    assert len(along) >= 20, "robots found on the real samples"
    med = np.median(along, axis=0)
    assert np.all(np.abs(med) <= MAX_ALONG_PX), f"median along-axis offset body {med[0]:+.1f}, tail {med[1]:+.1f} px"
