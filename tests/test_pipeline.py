"""fishjax.data.pipeline: letterbox, flips, HSV jitter and batches on tiny datasets."""

import json

import cv2
import numpy as np
import pytest

from fishjax.data import DatasetError, load_coco
from fishjax.data.pipeline import (
    benchmark,
    flip,
    hflip_boxes,
    hflip_points,
    hsv_jitter,
    hsv_lut,
    letterbox,
    letterbox_params,
    load_example,
    make_batches,
    vflip_boxes,
    vflip_points,
)

W, H = 752, 480
S = 416 / 752
CATEGORY = {"id": 1, "name": "fish", "keypoints": ["head", "body", "tail"], "skeleton": [[1, 2], [2, 3]]}


def dot_set(root, n_images=6, robots_per_image=1, seed=0):
    """Black 752x480 JPEGs with one white dot (radius 2) at each robot's head keypoint."""
    rng = np.random.default_rng(seed)
    d = root / "trainImages"
    d.mkdir(parents=True, exist_ok=True)
    images, anns = [], []
    for i in range(n_images):
        img = np.zeros((H, W, 3), np.uint8)
        images.append({"id": f"{i:05d}", "file_name": f"{i:05d}.jpg", "width": W, "height": H})
        for _ in range(robots_per_image):
            hx, hy = int(rng.integers(20, W - 120)), int(rng.integers(20, H - 20))
            if robots_per_image == 1:
                cv2.circle(img, (hx, hy), 2, (255, 255, 255), -1)
            anns.append(
                {
                    "id": len(anns) + 1,
                    "image_id": f"{i:05d}",
                    "category_id": 1,
                    "keypoints": [hx, hy, 2, hx + 55, hy, 2, hx + 98, hy, 2],
                    "bbox": [hx - 3, hy - 10, 104, 20],
                }
            )
        cv2.imwrite(str(d / f"{i:05d}.jpg"), img, [cv2.IMWRITE_JPEG_QUALITY, 95])
    path = root / "trainImages.json"
    path.write_text(json.dumps({"images": images, "annotations": anns, "categories": [CATEGORY]}))
    return load_coco(path)


def test_letterbox_known_values_and_inverse():
    lb = letterbox_params((W, H))
    assert lb.scale == pytest.approx(0.5532, abs=1e-4) and lb.pad == (0.0, 0.0)
    corners = np.array([[0, 0], [751, 479]], np.float64)
    expected = np.array([[0.5 * S - 0.5, 0.5 * S - 0.5], [751.5 * S - 0.5, 479.5 * S - 0.5]])
    np.testing.assert_allclose(lb.to_net(corners), expected, atol=1e-12)
    np.testing.assert_allclose(lb.to_net(corners)[0], [-0.22340, -0.22340], atol=1e-5)
    np.testing.assert_allclose(lb.to_net(corners)[1], [415.22340, 264.75532], atol=1e-5)
    xy = np.random.default_rng(0).uniform(-10, 800, (5, 3, 2))
    np.testing.assert_allclose(lb.to_native(lb.to_net(xy)), xy, rtol=0, atol=1e-9)
    np.testing.assert_allclose(lb.to_net(lb.to_native(xy)), xy, rtol=0, atol=1e-9)
    boxes = np.array([[10.0, 20.0, 30.0, 40.0]])
    np.testing.assert_allclose(lb.boxes_to_native(lb.boxes_to_net(boxes)), boxes, atol=1e-9)

    c = letterbox_params((W, H), align="center")
    assert c.pad == (0.0, 11.0)  # floor((288 - 265.53) / 2)
    np.testing.assert_allclose(c.to_native(c.to_net(xy)), xy, atol=1e-9)


@pytest.mark.parametrize("align", ["topleft", "center"])
def test_letterbox_image_content(align):
    img = np.full((H, W, 3), 200, np.uint8)
    out, lb = letterbox(img, align=align)
    assert out.shape == (288, 416, 3) and out.dtype == np.uint8
    top = int(lb.pad[1])
    assert (out[top + 1 : top + 264, :] == 200).all()  # content
    assert (out[top + 267 :] == 0).all() and (out[:top] == 0).all()  # black padding
    # The affine is the labels' map: a dot lands where to_net says.
    img = np.zeros((H, W, 3), np.uint8)
    img[300:303, 500:503] = 255
    out, lb = letterbox(img, align=align)
    peak = np.unravel_index(np.argmax(out[..., 0]), out.shape[:2])[::-1]
    assert np.abs(np.array(peak) - lb.to_net([501, 301])).max() <= 0.5 + 1e-9


def test_flip_known_values_and_twice_identity():
    assert hflip_points([[0.0, 5.0]], W).tolist() == [[751.0, 5.0]]
    assert vflip_points([[3.0, 0.0]], H).tolist() == [[3.0, 479.0]]
    assert hflip_boxes([[10.0, 20.0, 30.0, 40.0]], W).tolist() == [[711.0, 20.0, 30.0, 40.0]]
    assert vflip_boxes([[10.0, 20.0, 30.0, 40.0]], H).tolist() == [[10.0, 419.0, 30.0, 40.0]]

    rng = np.random.default_rng(1)
    kps = np.concatenate([rng.uniform(0, 751, (4, 3, 2)), rng.integers(0, 3, (4, 3, 1))], -1).astype(np.float32)
    boxes = rng.uniform(0, 400, (4, 4)).astype(np.float32)
    img = rng.integers(0, 256, (H, W, 3), dtype=np.uint8)
    for hf, vf in [(True, False), (False, True), (True, True)]:
        i1, k1, b1 = flip(img, kps, boxes, horizontal=hf, vertical=vf)
        i2, k2, b2 = flip(i1, k1, b1, horizontal=hf, vertical=vf)
        assert np.array_equal(i2, img) and np.array_equal(k2, kps) and np.array_equal(b2, boxes)
        assert np.array_equal(k1[..., 2], kps[..., 2])  # v kept, identities kept
    # Pixel (x, y) goes to (W-1-x, y), and a point labelled at that pixel goes with it.
    i1, k1, _ = flip(img, np.array([[[7, 9, 2]] * 3], np.float32), np.zeros((1, 4)), horizontal=True, vertical=False)
    assert np.array_equal(i1[9, 744], img[9, 7]) and k1[0, 0].tolist() == [744.0, 9.0, 2.0]
    # Box corners are points: the flipped box still holds the flipped keypoints.
    k = np.array([[[100, 50, 2], [120, 60, 2], [140, 70, 2]]], np.float32)
    b = np.array([[100, 50, 40, 20]], np.float32)
    _, k1, b1 = flip(img, k, b, horizontal=True, vertical=True)
    assert (k1[0, :, 0] >= b1[0, 0]).all() and (k1[0, :, 0] <= b1[0, 0] + b1[0, 2]).all()
    assert (k1[0, :, 1] >= b1[0, 1]).all() and (k1[0, :, 1] <= b1[0, 1] + b1[0, 3]).all()


def test_hsv_jitter_deterministic_and_bounded():
    img = np.random.default_rng(0).integers(0, 256, (288, 416, 3), dtype=np.uint8)
    a = hsv_jitter(img, np.random.default_rng(5))
    b = hsv_jitter(img, np.random.default_rng(5))
    c = hsv_jitter(img, np.random.default_rng(6))
    assert a.shape == img.shape and a.dtype == np.uint8
    assert np.array_equal(a, b) and not np.array_equal(a, c)
    lut = hsv_lut(0.0, 1.0, 1.0)
    assert lut.shape == (256, 1, 3) and np.array_equal(lut[:180, 0, 0], np.arange(180))
    assert hsv_lut(0.1, 1.0, 1.0)[175, 0, 0] == (175 + 18) % 180  # hue wraps around
    assert hsv_lut(0.0, 1.2, 0.7)[250, 0].tolist()[1:] == [255, 175]  # clipped, scaled
    black = np.zeros((8, 8, 3), np.uint8)
    assert (hsv_jitter(black, np.random.default_rng(0)) == 0).all()  # padding stays black


def test_make_batches_shapes_masks_and_determinism(tmp_path):
    cs = dot_set(tmp_path, n_images=7, robots_per_image=2)
    batches = list(make_batches(cs, 3, seed=1, epoch=0))
    assert len(batches) == 2  # 7 // 3: the partial batch is dropped in training
    b = batches[0]
    assert b["image"].shape == (3, 288, 416, 3) and b["image"].dtype == np.uint8
    assert b["keypoints"].shape == (3, 8, 3, 3) and b["keypoints"].dtype == np.float32
    assert b["boxes"].shape == (3, 8, 4) and b["areas"].shape == (3, 8) and b["mask"].shape == (3, 8)
    assert b["mask"].dtype == bool and b["mask"].sum(1).tolist() == [2, 2, 2]
    assert (b["keypoints"][~b["mask"]] == 0).all() and (b["areas"][b["mask"]] > 0).all()
    np.testing.assert_allclose(b["areas"][0, 0], cs.samples[b["image_index"][0]].areas[0] * S**2, rtol=1e-5)
    idx = np.concatenate([x["image_index"] for x in batches])
    assert len(set(idx.tolist())) == 6

    again = list(make_batches(cs, 3, seed=1, epoch=0, num_workers=1))
    for x, y in zip(batches, again):
        assert x.keys() == y.keys() and all(np.array_equal(x[k], y[k]) for k in x)
    other = np.concatenate([x["image_index"] for x in make_batches(cs, 3, seed=1, epoch=1)])
    assert not np.array_equal(idx, other)
    # Augmentation belongs to the image, not to its batch: batch size 1 gives the same rows.
    ones = {int(x["image_index"][0]): x for x in make_batches(cs, 1, seed=1, epoch=0)}
    row = ones[int(b["image_index"][1])]
    assert np.array_equal(row["image"][0], b["image"][1]) and np.array_equal(row["keypoints"][0], b["keypoints"][1])

    ev = list(make_batches(cs, 3, seed=1, epoch=0, augment=False))
    assert len(ev) == 3 and np.concatenate([x["image_index"] for x in ev]).tolist() == [0, 1, 2, 3, 4, 5, 6, -1, -1]
    assert not ev[-1]["mask"][1:].any() and not ev[0]["flip"].any()
    k0 = cs.samples[0].keypoints
    np.testing.assert_allclose(ev[0]["keypoints"][0, :2, :, :2], (k0[..., :2] + 0.5) * S - 0.5, atol=1e-4)


def test_make_batches_keeps_first_max_robots_and_warns_once(tmp_path):
    cs = dot_set(tmp_path, n_images=2, robots_per_image=5)
    with pytest.warns(UserWarning, match="max_robots=3") as rec:
        b = next(make_batches(cs, 2, seed=0, epoch=0, max_robots=3, augment=False))
    assert len(rec) == 1 and b["mask"].all()
    np.testing.assert_allclose(
        b["keypoints"][0, :, 0, 0], (cs.samples[0].keypoints[:3, 0, 0] + 0.5) * S - 0.5, atol=1e-4
    )


def test_keypoints_follow_the_image_under_augmentation(tmp_path):
    cs = dot_set(tmp_path, n_images=4)
    flips = []
    for epoch in range(6):
        for b in make_batches(cs, 4, seed=3, epoch=epoch):
            for row in range(4):
                gray = b["image"][row].astype(np.float64).sum(-1)
                peak = np.array(np.unravel_index(np.argmax(gray), gray.shape)[::-1])
                head = b["keypoints"][row, 0, 0, :2]
                assert np.abs(peak - head).max() <= 1.0, (epoch, row, peak, head, b["flip"][row])
                ys, xs = np.nonzero(gray > 0.5 * gray.max())
                w = gray[ys, xs]
                centroid = np.array([(xs * w).sum(), (ys * w).sum()]) / w.sum()
                assert np.linalg.norm(centroid - head) < 0.35  # measured <= 0.27
                box = b["boxes"][row, 0]
                assert box[0] <= head[0] <= box[0] + box[2] and box[1] <= head[1] <= box[1] + box[3]
            flips.append(b["flip"])
    flips = np.concatenate(flips)
    assert flips[:, 0].any() and flips[:, 1].any() and (~flips).any()


def test_crops_keep_labels_on_the_image(tmp_path):
    """Zoomed training windows: the dot stays under its head label; hidden or cut labels follow the window."""
    cs = dot_set(tmp_path, n_images=6)
    seen, scales = 0, []
    for epoch in range(4):
        for b in make_batches(cs, 3, seed=5, epoch=epoch, crop_wh=(160, 96), scale_range=(0.8, 1.25)):
            assert b["image"].shape == (3, 96, 160, 3)
            scales.extend(b["scale"] / S)
            for row in range(3):
                kp, box = b["keypoints"][row, 0], b["boxes"][row, 0]
                visible = kp[:, 2] > 0
                inside = (kp[:, 0] >= 0) & (kp[:, 0] <= 159) & (kp[:, 1] >= 0) & (kp[:, 1] <= 95)
                assert not (visible & ~inside).any()
                if not b["mask"][row, 0]:
                    continue
                assert box[0] >= 0 and box[1] >= 0 and box[0] + box[2] <= 160 + 1e-6 and box[1] + box[3] <= 96 + 1e-6
                if visible[0] and 3 <= kp[0, 0] <= 156 and 3 <= kp[0, 1] <= 92:
                    gray = b["image"][row].astype(np.float64).sum(-1)
                    peak = np.array(np.unravel_index(np.argmax(gray), gray.shape)[::-1])
                    assert np.abs(peak - kp[0, :2]).max() <= 1.0, (epoch, row, peak, kp[0])
                    seen += 1
    assert seen >= 12  # most windows are centred near a robot
    assert 0.8 <= min(scales) < 0.95 and 1.1 < max(scales) <= 1.25


def test_unreadable_image_raises_in_batches(tmp_path):
    cs = dot_set(tmp_path, n_images=2)
    cs.samples[1].path.write_bytes(b"garbage" * 10)
    with pytest.raises(DatasetError, match="unreadable JPEG"):
        list(make_batches(cs, 2, seed=0, epoch=0))
    with pytest.raises(DatasetError, match="unreadable JPEG"):
        load_example(cs.samples[1], None)


def test_benchmark_runs(tmp_path, capsys):
    cs = dot_set(tmp_path, n_images=4)
    ips = benchmark(cs, batch_size=2, n_batches=3)
    assert ips > 0 and "images_per_s" in capsys.readouterr().out
