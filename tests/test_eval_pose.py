"""fishjax.eval.pose on tiny hand-made GT files whose scores are known in closed form.

OKS (pycocotools): e_k = d_k^2 / (2 sigma)^2 / (area + eps) / 2, OKS = mean_k exp(-e_k) over visible
keypoints, i.e. a Gaussian of standard deviation sqrt(area) * 2 * sigma. AP over the thresholds
0.50:0.05:0.95 of one robot with one prediction = the share of thresholds its OKS reaches.
"""

import json
import math

import cv2
import numpy as np
import pytest

from fishjax.data import DatasetError, load_coco
from fishjax.eval import evaluate_pose, format_report, match_image, oks
from fishjax.eval import pose as pose_mod

CATEGORY = {
    "id": 1,
    "name": "fish",
    "supercategory": "fish",
    "keypoints": ["head", "body", "tail"],
    "skeleton": [[1, 2], [2, 3]],
}
THRESHOLDS = np.linspace(0.5, 0.95, 10)
SIGMA = 0.063


def robot(x0, y0):
    """Horizontal robot: head (x0, y0), body 55 px behind, tail 100 px behind: L = 100, 0.10 L^2 = 1000."""
    return [x0, y0, 2, x0 + 55, y0, 2, x0 + 100, y0, 2]


def write_gt(tmp_path, images, *, area=1000.0, name="gt"):
    """images: {image_id: [keypoints, ...]}; area=None writes no area field. Returns the json path."""
    folder = tmp_path / name
    folder.mkdir(parents=True, exist_ok=True)
    imgs, anns = [], []
    for k, (iid, robots) in enumerate(images.items()):
        fn = f"img{k}.png"
        assert cv2.imwrite(str(folder / fn), np.zeros((480, 752, 3), np.uint8))  # the size the json says
        imgs.append({"id": iid, "file_name": fn, "width": 752, "height": 480})
        for kps in robots:
            x = kps[0::3]
            a = {
                "id": len(anns) + 1,
                "image_id": iid,
                "category_id": 1,
                "keypoints": list(kps),
                "num_keypoints": 3,
                "bbox": [min(x) - 4, kps[1] - 10, max(x) - min(x) + 8, 20],
                "iscrowd": 0,
            }
            if area is not None:
                a["area"] = area
            anns.append(a)
    path = tmp_path / f"{name}.json"
    path.write_text(json.dumps({"images": imgs, "annotations": anns, "categories": [CATEGORY]}))
    return path


def preds_for(images, shift=(0.0, 0.0), score=0.9):
    out = []
    for iid, robots in images.items():
        for kps in robots:
            k = list(kps)
            for j in range(3):
                k[3 * j] += shift[0]
                k[3 * j + 1] += shift[1]
                k[3 * j + 2] = 1.0  # per-keypoint confidence, not used by OKS
            out.append({"image_id": iid, "category_id": 1, "keypoints": k, "score": score})
    return out


def expected_ap(oks_value):
    return float(np.mean(oks_value >= THRESHOLDS))


ONE = {1: [robot(100.0, 100.0)]}


def test_perfect_predictions(tmp_path):
    images = {1: [robot(100.0, 100.0), robot(100.0, 200.0)], 2: [robot(300.0, 300.0)]}
    r = evaluate_pose(write_gt(tmp_path, images), preds_for(images))
    assert (r["AP"], r["AP50"], r["AP75"]) == pytest.approx((1.0, 1.0, 1.0), abs=1e-12)
    assert (r["PCK2"], r["PCK5"], r["PCK10"]) == (1.0, 1.0, 1.0)
    assert (r["rmse_head"], r["rmse_body"], r["rmse_tail"]) == (0.0, 0.0, 0.0)
    assert (r["n_images"], r["n_gt"], r["n_pred"], r["n_matched"], r["n_visible"]) == (2, 3, 3, 3, 9)


@pytest.mark.parametrize(
    "shift, oks_expected, ap_expected",
    [
        ((1.0, 0.0), 0.96900, 1.0),  # 1 px: OKS 0.969 clears even 0.95
        ((1.0, 1.0), 0.93895, 0.9),  # 1.41 px: all thresholds but 0.95
        ((1.5, 0.0), 0.93159, 0.9),
        ((2.0, 0.0), 0.88164, 0.8),  # 2 px: AP50 = AP75 = 1
        ((3.0, 0.0), 0.75318, 0.6),
        ((10.0, 0.0), 0.04288, 0.0),  # 10 px: nothing
    ],
)
def test_shift_ap_matches_the_oks_formula(tmp_path, shift, oks_expected, ap_expected):
    d = math.hypot(*shift)
    area = 1000.0
    # pycocotools: vars = (2 sigma)^2, e = d^2 / vars / (area + eps) / 2.
    oks_value = math.exp(-(d**2) / (2 * SIGMA) ** 2 / (area + np.spacing(1)) / 2)
    assert oks_value == pytest.approx(oks_expected, abs=1e-5)
    gt_kps = np.array(robot(100.0, 100.0), float).reshape(3, 3)
    assert oks(gt_kps[:, :2] + shift, gt_kps, area) == pytest.approx(oks_value, rel=1e-12)
    assert expected_ap(oks_value) == ap_expected

    r = evaluate_pose(write_gt(tmp_path, ONE, area=area), preds_for(ONE, shift))
    assert r["AP"] == pytest.approx(ap_expected, abs=1e-12)
    # (pycocotools' precision is tp / (tp + fp + eps): 1 - 2e-16 rather than 1)
    assert r["AP50"] == pytest.approx(1.0 if oks_value >= 0.5 else 0.0, abs=1e-12)
    assert r["AP75"] == pytest.approx(1.0 if oks_value >= 0.75 else 0.0, abs=1e-12)
    assert r["PCK2"] == (1.0 if d <= 2 else 0.0)
    assert r["PCK5"] == (1.0 if d <= 5 else 0.0)
    assert r["PCK10"] == 1.0
    for name in ("head", "body", "tail"):
        assert r[f"rmse_{name}"] == pytest.approx(d, rel=1e-9)


def test_design_claims_about_the_oks_scale():
    """DESIGN.md: area 1000 px^2 -> a 4 px standard deviation (tau = 4.0); AP 0.9 needs ~1 px; AP50 ~1 at 2 px."""
    area = 1000.0
    sd = math.sqrt(area) * 2 * SIGMA  # OKS = exp(-d^2 / (2 sd^2))
    assert sd == pytest.approx(3.984, abs=1e-3)
    gt_kps = np.array(robot(0.0, 0.0), float).reshape(3, 3)
    assert oks(gt_kps[:, :2] + [sd, 0.0], gt_kps, area) == pytest.approx(math.exp(-0.5), rel=1e-9)

    def d_for(oks_thr):  # distance at which OKS falls to oks_thr
        return sd * math.sqrt(-2 * math.log(oks_thr))

    assert d_for(0.95) == pytest.approx(1.27, abs=0.01)  # AP = 1 below 1.27 px
    assert d_for(0.90) == pytest.approx(1.83, abs=0.01)  # AP >= 0.9 below 1.83 px ("about 1 px")
    assert d_for(0.50) == pytest.approx(4.69, abs=0.01)  # AP50 = 1 up to 4.7 px (so at 2 px)


def test_missing_robot_lowers_ap_and_pck(tmp_path):
    images = {1: [robot(100.0, 100.0), robot(100.0, 300.0)]}
    preds = preds_for({1: images[1][:1]})
    r = evaluate_pose(write_gt(tmp_path, images), preds)
    # Recall stops at 0.5 with precision 1: 51 of the 101 recall points (0.00..0.50) have precision 1.
    assert r["AP"] == pytest.approx(51 / 101, abs=1e-12)
    assert r["AP50"] == pytest.approx(51 / 101, abs=1e-12)
    assert r["PCK2"] == r["PCK5"] == r["PCK10"] == 0.5
    assert r["rmse_head"] == 0.0 and r["n_matched"] == 1


def test_false_positive_lowers_ap_not_pck(tmp_path):
    gt = write_gt(tmp_path, ONE)
    fp = {"image_id": 1, "category_id": 1, "keypoints": robot(400.0, 400.0), "score": 0.95}
    r = evaluate_pose(gt, preds_for(ONE, score=0.5) + [fp])
    assert r["AP"] == pytest.approx(0.5, abs=1e-12)  # precision 1/2 at every recall
    assert r["PCK2"] == 1.0 and r["n_pred"] == 2 and r["n_matched"] == 1


def test_string_image_ids_no_area_default(tmp_path, monkeypatch):
    images = {"00089": [robot(100.0, 100.0)], "00090": [robot(200.0, 150.0), robot(200.0, 300.0)]}
    gt = write_gt(tmp_path, images, area=None)
    seen = {}
    real = pose_mod._cocoeval

    def spy(gt_anns, dt_anns, img_ids, sigmas, verbose):
        seen["areas"] = [a["area"] for a in gt_anns]
        seen["img_ids"] = img_ids
        return real(gt_anns, dt_anns, img_ids, sigmas, verbose)

    monkeypatch.setattr(pose_mod, "_cocoeval", spy)
    r = evaluate_pose(gt, preds_for(images, (1.0, 1.0)))
    # No area in the file: 0.10 * L^2 with L = 55 + 45 = 100 px.
    assert seen["areas"] == [1000.0, 1000.0, 1000.0]
    assert seen["img_ids"] == [1, 2]  # "00089", "00090" -> 1, 2 for pycocotools
    assert r["AP"] == pytest.approx(0.9, abs=1e-12)  # the 1.41 px case at area 1000
    assert r["n_images"] == 2 and r["n_gt"] == 3


def test_box_area_in_file_is_not_a_silhouette(tmp_path):
    # area == bbox w*h (what labelling tools write) is replaced by 0.10 L^2, as the loader does.
    r_box = evaluate_pose(write_gt(tmp_path, ONE, area=108.0 * 20.0, name="box"), preds_for(ONE, (1.0, 1.0)))
    r_len = evaluate_pose(write_gt(tmp_path, ONE, area=None, name="none"), preds_for(ONE, (1.0, 1.0)))
    r_zero = evaluate_pose(write_gt(tmp_path, ONE, area=0.0, name="zero"), preds_for(ONE, (1.0, 1.0)))
    assert r_box["AP"] == r_len["AP"] == r_zero["AP"] == pytest.approx(0.9, abs=1e-12)
    # A true silhouette area of 3000 px^2 widens the OKS: 1.41 px now clears 0.95.
    r_big = evaluate_pose(write_gt(tmp_path, ONE, area=3000.0, name="big"), preds_for(ONE, (1.0, 1.0)))
    assert r_big["AP"] == pytest.approx(1.0, abs=1e-12)


def test_mixed_int_and_string_ids(tmp_path):
    images = {7: [robot(100.0, 100.0)], "00008": [robot(300.0, 100.0)]}
    gt = write_gt(tmp_path, images)
    preds = preds_for(images)
    preds[0]["image_id"] = "7"  # the loader forgives str/int mismatches; so does the evaluation
    r = evaluate_pose(gt, preds)
    assert r["AP"] == pytest.approx(1.0, abs=1e-12) and r["n_pred"] == 2


def test_image_subset(tmp_path):
    images = {"a": [robot(100.0, 100.0)], "b": [robot(100.0, 100.0)]}
    gt = write_gt(tmp_path, images)
    preds = preds_for({"a": images["a"]}) + preds_for({"b": images["b"]}, (10.0, 0.0))
    # One of two robots found at the top score: precision 1 up to recall 0.5, as with a missing robot.
    assert evaluate_pose(gt, preds)["AP"] == pytest.approx(51 / 101, abs=1e-12)
    ra = evaluate_pose(gt, preds, image_ids=["a"])
    rb = evaluate_pose(gt, preds, image_ids=["b"])
    assert (ra["AP"], ra["PCK2"], ra["n_images"], ra["n_pred"]) == pytest.approx((1.0, 1.0, 1, 1), abs=1e-12)
    assert (rb["AP"], rb["PCK2"], rb["PCK10"]) == (0.0, 0.0, 1.0)
    with pytest.raises(ValueError, match=r"gt\.json: image_ids: no image with id 'c'"):
        evaluate_pose(gt, preds, image_ids=["c"])


def test_empty_predictions_score_zero(tmp_path):
    gt = write_gt(tmp_path, ONE)
    empty = tmp_path / "empty.json"
    empty.write_text("[]")
    for pred in ([], empty):
        r = evaluate_pose(gt, pred)
        assert (r["AP"], r["AP50"], r["AP75"], r["PCK2"], r["PCK10"]) == (0.0, 0.0, 0.0, 0.0, 0.0)
        assert r["rmse_head"] is None and r["n_pred"] == 0
    text = format_report(r)
    assert "no predictions" in text and "RMSE px head n/a" in text


def test_bad_predictions_raise_naming_the_file(tmp_path):
    gt = write_gt(tmp_path, ONE)
    good = preds_for(ONE)[0]

    def check(records, pattern):
        path = tmp_path / "pred.json"
        path.write_text(json.dumps(records))  # json writes NaN as NaN, which json.load reads back
        with pytest.raises(ValueError, match=pattern) as e:
            evaluate_pose(gt, path)
        assert "pred.json" in str(e.value)

    check([{**good, "image_id": 99}], r"prediction #0 \(image_id=99\): image_id 99 is not in the GT file .*gt\.json")
    check([good, {**good, "keypoints": good["keypoints"][:6]}], r"prediction #1 .*keypoints must be 9 numbers.*got 6")
    check([{**good, "keypoints": [float("nan")] + good["keypoints"][1:]}], r"NaN or inf in keypoints")
    check([{**good, "score": float("nan")}], r"score nan is not a finite number")
    check([{k: v for k, v in good.items() if k != "score"}], r"no 'score'")
    check([{**good, "category_id": 2}], r"category_id 2 is not a GT category")
    check({"image_id": 1}, r"top level is a dict, expected a list")
    with pytest.raises(ValueError, match=r"nope\.json: missing file"):
        evaluate_pose(gt, tmp_path / "nope.json")
    with pytest.raises(DatasetError, match=r"missing\.json: file: missing file"):
        evaluate_pose(tmp_path / "missing.json", [])


def test_bbox_and_keypoint_scores_are_ignored(tmp_path):
    gt = write_gt(tmp_path, ONE)
    p = preds_for(ONE, (1.0, 1.0))
    no_conf = [v if i % 3 != 2 else 0.0 for i, v in enumerate(p[0]["keypoints"])]
    p_box = [{**p[0], "bbox": [0, 0, 5, 5], "keypoints": no_conf}]
    assert evaluate_pose(gt, p_box) == evaluate_pose(gt, p)
    assert p_box[0]["bbox"] == [0, 0, 5, 5] and "id" not in p_box[0]  # the caller's records are not touched


def test_hungarian_beats_greedy_for_touching_robots():
    a, b = robot(100.0, 100.0), robot(100.0, 120.0)  # side by side, 20 px apart
    gt = np.array([a, b], float).reshape(2, 3, 3)
    # p1 is a little nearer b (9 px vs 11); greedy-by-score would give p1 to b and leave p2 31 px from a.
    pred = np.stack([gt[0, :, :2] + [0.0, 11.0], gt[0, :, :2] + [0.0, 31.0]])
    gi, pi = match_image(pred, gt)
    assert sorted(zip(gi.tolist(), pi.tolist())) == [(0, 0), (1, 1)]
    # Beyond the gate nothing matches; a robot without a visible keypoint is never matched.
    gi, _ = match_image(gt[:1, :, :2] + [60.0, 0.0], gt[:1], match_px=50.0)
    assert gi.size == 0
    hidden = gt.copy()
    hidden[:, :, 2] = 0
    assert match_image(pred, hidden)[0].size == 0


def test_per_keypoint_rmse_and_invisible_points(tmp_path):
    gt_kps = robot(100.0, 100.0)
    gt_kps[8] = 0  # hidden tail: not scored by OKS, PCK or RMSE
    images = {1: [gt_kps]}
    p = preds_for(images)
    p[0]["keypoints"][0] += 3.0  # head 3 px off
    p[0]["keypoints"][6] += 40.0  # hidden tail far off: does not matter
    r = evaluate_pose(write_gt(tmp_path, images), p)
    assert r["rmse_head"] == pytest.approx(3.0) and r["rmse_body"] == 0.0 and r["rmse_tail"] is None
    assert (r["PCK2"], r["PCK5"], r["n_visible"]) == (0.5, 1.0, 2)
    oks_value = (math.exp(-9 / (2 * SIGMA) ** 2 / 1000 / 2) + 1) / 2  # mean over head, body
    assert r["AP"] == pytest.approx(expected_ap(oks_value), abs=1e-12)


def test_sigmas_per_keypoint(tmp_path):
    gt = write_gt(tmp_path, ONE)
    p = preds_for(ONE, (2.0, 0.0))
    assert evaluate_pose(gt, p)["AP"] == pytest.approx(0.8)
    # Doubling sigma: OKS = exp(-4 / 4 / 31.75) = 0.969.
    assert evaluate_pose(gt, p, sigmas=[0.126] * 3)["AP"] == pytest.approx(1.0, abs=1e-12)
    with pytest.raises(ValueError, match="sigmas"):
        evaluate_pose(gt, p, sigmas=[0.1, 0.1])


def test_quiet_unless_verbose(tmp_path, capsys):
    gt = write_gt(tmp_path, ONE)
    loaded = load_coco(gt)
    r = evaluate_pose(loaded, preds_for(ONE))  # an already loaded CocoSet works too
    assert capsys.readouterr().out == ""
    evaluate_pose(loaded, preds_for(ONE), verbose=True)
    assert "Accumulating" in capsys.readouterr().out
    text = format_report(r)
    assert "OKS AP 1.000" in text and "@2px 1.000" in text and "maxDets 20" in text
    json.dumps(r)  # plain JSON for `fishjax eval pose --json`


def test_labels_only_gt_needs_no_image_files(tmp_path):
    import json as _json

    gt = {
        "images": [{"id": "00089", "file_name": "00089.jpg", "width": 752, "height": 480}],
        "annotations": [
            {
                "id": 1,
                "image_id": "00089",
                "category_id": 1,
                "bbox": [90, 90, 80, 30],
                "keypoints": [100, 100, 2, 155, 100, 2, 200, 100, 2],
            }
        ],
        "categories": [{"id": 1, "name": "fish", "keypoints": ["head", "body", "tail"], "skeleton": [[1, 2], [2, 3]]}],
    }
    path = tmp_path / "labels.json"
    path.write_text(_json.dumps(gt))  # and no labels/ image folder at all
    pred = [{"image_id": "00089", "category_id": 1, "score": 0.9, "keypoints": [100, 100, 1, 155, 100, 1, 200, 100, 1]}]
    from fishjax.eval import evaluate_pose

    assert evaluate_pose(path, pred)["AP"] == pytest.approx(1.0, abs=1e-12)
