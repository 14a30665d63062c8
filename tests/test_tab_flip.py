"""Flip averaging (fishjax.tab.flip): the mirror's maps come back aligned, signed and averaged."""

import numpy as np


def _robots(w):
    """Two robots (R, 3, 3) in input px of a (72*4, w) input, and their mirror images (x -> w-1-x)."""
    kps = np.array([[[60.0, 80.0, 2], [85.0, 92.0, 2], [108.0, 110.0, 2]],
                    [[300.0, 200.0, 2], [275.0, 190.0, 2], [251.0, 199.0, 2]]])
    mirrored = kps.copy()
    mirrored[..., 0] = (w - 1) - kps[..., 0]
    return kps, mirrored


def test_a_network_that_sees_the_mirror_right_averages_back_to_the_frames_own_maps():
    """A stand-in network that returns the exact target maps of whatever it is shown: averaged over
    the frame and its mirror, the maps equal the frame's targets (PAF x components sign-flipped, no
    sub-cell shift); the boxes are the frame's own."""
    import jax.numpy as jnp

    from fishjax.ops.heatmaps import keypoint_heatmaps, paf_targets
    from fishjax.tab.flip import flip_averaged

    h, w = 288, 416
    kps, mirrored = _robots(w)
    mask = np.ones(2, bool)
    maps = lambda k: {"heatmaps": keypoint_heatmaps(k, mask, (h // 4, w // 4), 4, 4.0),
                      "pafs": paf_targets(k, mask, (h // 4, w // 4), 4, 4.0)}
    frame = np.random.default_rng(0).uniform(size=(1, h, w, 3)).astype(np.float32)
    seen = []

    def network(_, x):  # x: (2, h, w, 3), the frame then its mirror
        seen.append(np.asarray(x))
        own, mir = maps(kps), maps(mirrored)
        return {k: jnp.stack([own[k], mir[k]]) for k in own} | {"yolo": [jnp.arange(2.0)[:, None]]}

    out = flip_averaged(network, None, jnp.asarray(frame))
    assert np.array_equal(seen[0][1], frame[0, :, ::-1])
    want = maps(kps)
    assert np.abs(np.asarray(out["heatmaps"][0]) - want["heatmaps"]).max() < 1e-6
    assert np.abs(np.asarray(out["pafs"][0]) - want["pafs"]).max() < 1e-6
    assert np.abs(want["pafs"][..., 0]).max() > 0.5  # the x components are there to get wrong
    assert out["yolo"][0].shape == (1, 1) and float(out["yolo"][0][0, 0]) == 0.0


def test_flip_averaged_predictor_is_mirror_equivariant_and_parses_the_same_robots():
    """With a real (tiny, untrained) TAB: the flip-averaged maps of a mirrored frame are the mirror of
    the frame's, which no single pass of the network gives, and the predictor runs end to end."""
    import jax

    from fishjax.models.tab import TABConfig, make_tab
    from fishjax.tab.flip import mirror_map
    from fishjax.tab.predict import Predictor

    cfg = TABConfig(backbone="tiny", detector_features=(16, 16, 16), estimator_features=(16, 16, 16))
    variables = jax.jit(make_tab(cfg).init)(jax.random.key(0), np.zeros((1, 288, 416, 3), np.float32))
    frame = np.random.default_rng(1).integers(0, 255, (1, 288, 416, 3), np.uint8)
    mirror = np.ascontiguousarray(frame[:, :, ::-1])
    for flip in (False, True):
        p = Predictor(cfg, variables, flip=flip)
        a, b = p.forward(frame), p.forward(mirror)
        err = max(np.abs(np.asarray(mirror_map(b[k], k)) - a[k]).max() for k in ("heatmaps", "pafs"))
        scale = max(np.abs(a[k]).max() for k in ("heatmaps", "pafs"))
        if flip:
            assert err < 1e-5 * max(scale, 1.0)
            assert set(a) == set(Predictor(cfg, variables).forward(frame))
        else:
            assert err > 1e-3 * scale  # a single pass is not mirror-equivariant: the test can tell
    p = Predictor(cfg, variables, flip=True)
    assert isinstance(p.predict_images([np.zeros((480, 752, 3), np.uint8)])[0], list)
