"""Flip averaging (fishjax.tab.flip): the mirror's maps come back aligned, signed and averaged."""

import numpy as np

X_SIGN = {"heatmaps": np.ones(3), "pafs": np.array([-1.0, 1, -1, 1])}


def _mirror(m, name):
    """An independent numpy mirror of a (B, H, W, C) map: columns reversed, x components negated."""
    return np.asarray(m)[:, :, ::-1] * X_SIGN[name]


def test_a_network_that_sees_the_mirror_right_averages_back_to_the_frames_own_maps():
    """A stand-in network returns the exact target maps of what it is shown, plus an error +d on the
    frame and -d (mirrored) on its mirror: only a true average of the two, mirrored back without a
    sub-cell shift and with the vector x components sign-flipped, gives the frame's
    targets.  The boxes are the frame's own."""
    import jax.numpy as jnp

    from fishjax.ops.heatmaps import keypoint_heatmaps, paf_targets
    from fishjax.tab.flip import flip_averaged

    h, w = 288, 416
    kps = np.array(
        [
            [[60.0, 80.0, 2], [85.0, 92.0, 2], [108.0, 110.0, 2]],
            [[300.0, 200.0, 2], [275.0, 190.0, 2], [251.0, 199.0, 2]],
        ]
    )
    mirrored = kps.copy()
    mirrored[..., 0] = (w - 1) - kps[..., 0]  # the mirror image of pixel x is pixel w-1-x
    mask, hw = np.ones(2, bool), (h // 4, w // 4)

    def maps(k):
        return {
            "heatmaps": keypoint_heatmaps(k, mask, hw, 4, 4.0),
            "pafs": paf_targets(k, mask, hw, 4, 4.0),
        }

    rng = np.random.default_rng(0)
    err = {k: rng.normal(0, 0.1, v.shape).astype(np.float32) for k, v in maps(kps).items()}
    frame = rng.uniform(size=(1, h, w, 3)).astype(np.float32)
    seen = []

    def network(_, x):  # x: (2, h, w, 3), the frame then its mirror
        seen.append(np.asarray(x))
        own, mir = maps(kps), maps(mirrored)
        out = {k: jnp.stack([own[k] + err[k], mir[k] - _mirror(err[k][None], k)[0]]) for k in own}
        return out | {"yolo": [jnp.arange(2.0)[:, None]]}

    out = flip_averaged(network, None, jnp.asarray(frame))
    assert np.array_equal(seen[0][1], frame[0, :, ::-1])
    want = maps(kps)
    for k in want:
        assert np.abs(np.asarray(out[k][0]) - want[k]).max() < 1e-5, k
    assert np.abs(want["pafs"][..., 0]).max() > 0.5  # x parts to get wrong
    assert out["yolo"][0].shape == (1, 1) and float(out["yolo"][0][0, 0]) == 0.0


def test_flip_predictor_averages_the_frames_pass_with_the_mirrors_pass_mirrored_back():
    """With a real (tiny, untrained) TAB: Predictor(flip=True) gives the mean of a single pass on the
    frame and a single pass on its mirror mirrored back (independently, in numpy), with the same keys
    as a single pass; the predictor runs end to end; the tracker refuses it (its crops run one pass)."""
    import jax
    import pytest

    from fishjax.models.tab import TABConfig, make_tab
    from fishjax.tab.predict import Predictor
    from fishjax.track.detector import TABDetector

    cfg = TABConfig(backbone="tiny", detector_features=(16, 16, 16), estimator_features=(16, 16, 16))
    variables = jax.jit(make_tab(cfg).init)(jax.random.key(0), np.zeros((1, 288, 416, 3), np.float32))
    frame = np.random.default_rng(1).integers(0, 255, (1, 288, 416, 3), np.uint8)
    one, flip = Predictor(cfg, variables), Predictor(cfg, variables, flip=True)
    a, b = one.forward(frame), one.forward(np.ascontiguousarray(frame[:, :, ::-1]))
    got = flip.forward(frame)
    assert set(got) == set(a)
    for k in ("heatmaps", "pafs"):
        want = 0.5 * (a[k] + _mirror(b[k], k))
        assert np.abs(got[k] - want).max() < 1e-5 * max(np.abs(want).max(), 1.0), k
        assert np.abs(got[k] - a[k]).max() > 1e-3 * np.abs(a[k]).max()  # the mirror's pass changed it
    assert isinstance(flip.predict_images([np.zeros((480, 752, 3), np.uint8)])[0], list)
    with pytest.raises(ValueError, match="one pass"):
        TABDetector(flip)
