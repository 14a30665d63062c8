"""fishjax.ops.boxes: IoU, YOLOv3 targets / decoding, NMS on hand-made boxes."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from fishjax.ops.boxes import (
    GRID_SHAPES,
    STRIDES,
    decode_yolo,
    decode_yolo_scale,
    iou,
    nms,
    nms_fixed,
    shape_iou,
    xywh_to_xyxy,
    xyxy_to_xywh,
    yolo_ignore_mask,
    yolo_targets,
    yolo_targets_batch,
)

# Nine (w, h) anchors, small to large, 3 per stride (made up for the tests).
ANCHORS = np.array([[10, 10], [20, 10], [10, 20], [30, 15], [15, 30], [30, 30], [60, 30], [30, 60], [60, 60]], float)


def test_iou_known_boxes():
    a = np.array([[0, 0, 2, 2], [0, 0, 1, 1]], float)
    b = np.array([[1, 1, 3, 3], [0, 0, 2, 2], [5, 5, 6, 6]], float)
    want = np.array([[1 / 7, 1, 0], [0, 1 / 4, 0]])
    np.testing.assert_allclose(iou(a, b), want)
    np.testing.assert_allclose(iou(xyxy_to_xywh(a), xyxy_to_xywh(b), fmt="xywh"), want)
    np.testing.assert_allclose(np.asarray(jax.jit(iou)(jnp.asarray(a), jnp.asarray(b))), want, rtol=1e-6)
    assert iou(np.zeros((1, 4)), np.zeros((1, 4)))[0, 0] == 0  # empty union: 0, not NaN
    np.testing.assert_array_equal(xywh_to_xyxy(np.array([1.0, 2, 3, 4])), [1, 2, 4, 6])


def test_shape_iou():
    np.testing.assert_allclose(
        shape_iou(np.array([[30.0, 15]]), np.array([[30, 15], [15, 30], [60, 30]])), [[1, 225 / 675, 0.25]]
    )


def test_yolo_targets_known_box():
    # Centre (115, 49.5) px, 30 x 15 -> anchor 3 = stride 16's first; cell (3, 7).
    box = np.array([[100.0, 42.0, 30.0, 15.0]])
    t = yolo_targets(box, np.array([True]), ANCHORS)
    assert [x.shape for x in t] == [(36, 52, 3, 6), (18, 26, 3, 6), (9, 13, 3, 6)]
    assert t[0][..., 4].sum() == 0 and t[2][..., 4].sum() == 0 and t[1][..., 4].sum() == 1
    np.testing.assert_allclose(
        t[1][3, 7, 0], [(115.5 / 16) - 7, (50 / 16) - 3, 0, 0, 1, 2 - 450 / (416 * 288)], rtol=1e-6
    )
    # 60 x 24 -> anchor (60, 30) (shape IoU 0.8), the first of stride 32, at the corner cell.
    t = yolo_targets(np.array([[0.0, 0.0, 60.0, 24.0]]), np.array([True]), ANCHORS)
    ((i, j, a),) = np.argwhere(t[2][..., 4] == 1)
    assert (i, j, a) == (0, 0, 0)
    np.testing.assert_allclose(t[2][0, 0, 0, 2:4], [0.0, np.log(24 / 30)], rtol=1e-6)


def test_yolo_targets_skips_and_collisions():
    boxes = np.array([[100, 42, 30, 15], [101, 43, 28, 14], [10, 10, 0, 5], [200, 100, 30, 15]], float)
    mask = np.array([True, True, True, False])
    for order in ([0, 1, 2, 3], [1, 0, 2, 3]):
        t = yolo_targets(boxes[order], mask[order], ANCHORS)
        assert sum(x[..., 4].sum() for x in t) == 1  # boxes 0, 1 share the slot; 2 empty; 3 masked
        np.testing.assert_allclose(t[1][3, 7, 0, 2:4], [0, 0], atol=1e-7)  # the larger box won
    # A centre past the last cell is clipped into it with tx = 1.
    t = yolo_targets(np.array([[420.0, 280.0, 30.0, 30.0]]), np.array([True]), ANCHORS)
    np.testing.assert_allclose(t[1][17, 25, 2, :2], [1.0, 1.0])
    tb = yolo_targets_batch(boxes[None, :2].repeat(2, 0), np.array([[True, False], [False, False]]), ANCHORS)
    assert tb[1].shape == (2, 18, 26, 3, 6) and tb[1][0, ..., 4].sum() == 1 and tb[1][1].sum() == 0


def encode_as_raw(targets, big=20.0):
    """Raw network outputs that decode to the targets: logit(tx), tw, +-big objectness."""
    raws = []
    for t in targets:
        txy = np.clip(t[..., :2], 1e-6, 1 - 1e-6)
        obj = np.where(t[..., 4:5] > 0, big, -big)
        raws.append(np.concatenate([np.log(txy / (1 - txy)), t[..., 2:4], obj], -1).astype(np.float32))
    return raws


def test_decode_inverts_targets():
    rng = np.random.default_rng(0)
    wh = rng.uniform(8, 70, (6, 2))
    xy = rng.uniform(0, 1, (6, 2)) * (np.array([416, 288]) - wh)
    boxes = np.concatenate([xy, wh], 1)
    raws = encode_as_raw(yolo_targets(boxes, np.ones(6, bool), ANCHORS))
    dec = decode_yolo(raws, ANCHORS, STRIDES)
    assert dec.shape == (3 * sum(h * w for h, w in GRID_SHAPES), 5)
    got = dec[dec[:, 4] > 0.5]
    assert len(got) == 6
    want = xywh_to_xyxy(boxes)
    np.testing.assert_allclose(
        got[np.lexsort(got[:, :2].T[::-1])][:, :4], want[np.lexsort(want[:, :2].T[::-1])], atol=1e-3
    )
    # The jax version under jit gives the same numbers, with a batch dimension.
    fn = jax.jit(lambda r: decode_yolo(r, ANCHORS, STRIDES))
    got_j = np.asarray(fn([jnp.asarray(r)[None] for r in raws]))
    assert got_j.shape == (1,) + dec.shape
    np.testing.assert_allclose(got_j[0], dec, atol=1e-3, rtol=1e-5)


def test_decode_cell_centre():
    # tx = ty = 0 (sigmoid 0.5) and tw = th = 0 on cell (1, 2) of stride 8: the cell's centre.
    raw = np.zeros((3, 4, 3, 5), np.float32)
    d = decode_yolo_scale(raw, ANCHORS[:3], 8)
    np.testing.assert_allclose(d[1, 2, 1], [2 * 8 + 3.5 - 10, 8 + 3.5 - 5, 2 * 8 + 3.5 + 10, 8 + 3.5 + 5, 0.5])


def test_ignore_mask():
    gt = np.array([[0, 0, 10, 10], [50, 50, 60, 60]], float)
    pred = np.array([[1, 1, 10, 10], [0, 0, 20, 20], [50, 50, 60, 60], [100, 100, 110, 110]], float)
    np.testing.assert_array_equal(yolo_ignore_mask(pred, gt, np.array([True, True])), [True, False, True, False])
    np.testing.assert_array_equal(yolo_ignore_mask(pred, gt, np.array([True, False])), [True, False, False, False])
    got = jax.jit(yolo_ignore_mask)(jnp.asarray(pred)[None], jnp.asarray(gt)[None], jnp.array([[True, True]]))
    np.testing.assert_array_equal(np.asarray(got), [[True, False, True, False]])


THREE = np.array([[0, 0, 10, 10], [1, 1, 11, 11], [20, 20, 30, 30]], float)  # IoU(0, 1) = 81/119
SCORES = np.array([0.8, 0.9, 0.7])


def test_nms_three_boxes():
    np.testing.assert_array_equal(nms(THREE, SCORES, 0.5), [1, 2])
    np.testing.assert_array_equal(nms(THREE, SCORES, 0.7), [1, 0, 2])
    np.testing.assert_array_equal(nms(THREE, SCORES, 0.5, max_out=1), [1])
    assert nms(np.zeros((0, 4)), np.zeros(0)).shape == (0,)


@pytest.mark.parametrize("thr,want", [(0.5, [1, 2]), (0.7, [1, 0, 2])])
def test_nms_fixed_matches_nms(thr, want):
    idx, valid = nms_fixed(THREE, SCORES, thr, 4)
    assert idx.shape == (4,) and valid.shape == (4,)
    np.testing.assert_array_equal(np.asarray(idx)[np.asarray(valid)], want)
    idx, valid = nms_fixed(THREE, SCORES, thr, 4, score_threshold=0.75)
    np.testing.assert_array_equal(np.asarray(idx)[np.asarray(valid)], [i for i in want if SCORES[i] > 0.75])


def test_nms_fixed_random_and_top_k():
    rng = np.random.default_rng(3)
    xy = rng.uniform(0, 100, (60, 2))
    boxes = np.concatenate([xy, xy + rng.uniform(5, 30, (60, 2))], 1)
    scores = rng.uniform(0, 1, 60)
    idx, valid = nms_fixed(boxes, scores, 0.4, 60)
    np.testing.assert_array_equal(
        np.asarray(idx)[np.asarray(valid)], nms(boxes.astype(np.float32), scores.astype(np.float32), 0.4)
    )
    top = np.argsort(-scores)[:20]
    idx, valid = nms_fixed(boxes, scores, 0.4, 10, pre_nms_top_k=20)
    want = top[nms(boxes[top], scores[top], 0.4, max_out=10)]
    np.testing.assert_array_equal(np.asarray(idx)[np.asarray(valid)], want)
