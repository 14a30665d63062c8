"""Keypoint refinement (fishjax.tab.refine, fishjax.models.refiner): patches are centred where asked,
the symmetries move patch and target together, soft-argmax reads cell centres, a refiner learns to
find a spot, and only the parts asked for are moved."""

import json
from pathlib import Path

import numpy as np
import pytest

from fishjax.tab.refine import BUNDLED


def _spot(shape, x, y, sigma=1.2):
    """A float image with a Gaussian spot at (x, y) (pixel centres at integers)."""
    h, w = shape
    yy, xx = np.mgrid[0:h, 0:w]
    return np.exp(-((xx - x) ** 2 + (yy - y) ** 2) / (2 * sigma**2))


def _centroid(patch):
    """Intensity-weighted (dx, dy) of a patch's spot from the patch centre."""
    p = patch[..., 0].astype(np.float64)
    p = np.clip(p - np.median(p), 0, None)
    n = p.shape[0]
    c = np.arange(n) - (n - 1) / 2
    return np.array([(p.sum(0) * c).sum(), (p.sum(1) * c).sum()]) / p.sum()


def test_patches_are_centred_on_the_point_at_sub_pixel_precision():
    from fishjax.tab.refine import extract_patches

    img = (np.repeat(_spot((120, 160), 70.3, 51.6)[..., None], 3, axis=2) * 250).astype(np.uint8)
    p = extract_patches(img, np.array([[70.3, 51.6], [67.0, 55.0]]))
    assert p.shape == (2, 32, 32, 3) and p.dtype == np.uint8
    np.testing.assert_allclose(_centroid(p[0]), [0.0, 0.0], atol=0.08)
    np.testing.assert_allclose(_centroid(p[1]), [3.3, -3.4], atol=0.08)
    # scale 2: the patch covers 64 px, so the spot 6.6, -6.8 px away is 3.3, -3.4 patch px away
    p2 = extract_patches(img, np.array([[63.7, 58.4]]), scale=2.0)
    np.testing.assert_allclose(_centroid(p2[0]), [3.3, -3.4], atol=0.1)
    # and scale 1 by the affine path is the plain cut
    p1 = extract_patches(img, np.array([[67.0, 55.0]]), scale=1.0 + 1e-12)
    assert np.abs(p1.astype(int) - p[1:2].astype(int)).max() <= 1


def test_each_symmetry_moves_the_target_with_the_patch():
    """The target is the patch-centre-to-spot offset; after any of the 8 symmetries it must still
    point at the spot in the transformed patch."""
    from fishjax.tab.refine import dihedral, extract_patches

    img = (np.repeat(_spot((100, 100), 52.0, 47.5)[..., None], 3, axis=2) * 250).astype(np.uint8)
    centre = np.array([[48.5, 50.0]])
    target = np.array([[52.0 - 48.5, 47.5 - 50.0]], np.float32)
    patch = extract_patches(img, centre)
    np.testing.assert_allclose(_centroid(patch[0]), target[0], atol=0.08)
    seen = set()
    for code in range(8):
        p, t = dihedral(patch, target, np.array([code]))
        np.testing.assert_allclose(_centroid(p[0]), t[0], atol=0.08)
        seen.add(tuple(np.round(t[0], 3)))
    assert len(seen) == 8  # all eight are different transforms


def test_soft_argmax_of_a_sharp_peak_is_the_cell_centre_offset():
    import jax.numpy as jnp

    from fishjax.models.refiner import cell_offsets, soft_argmax

    logits = np.full((1, 16, 16, 3), -50.0, np.float32)
    logits[0, 3, 12, 0] = 50.0  # head at row 3, column 12
    logits[0, 8, 8, 1] = 50.0
    out = np.asarray(soft_argmax(jnp.asarray(logits)))
    c = np.asarray(cell_offsets(16))
    np.testing.assert_allclose(c[[0, 7, 8, 15]], [-15.0, -1.0, 1.0, 15.0])  # 32 px patch, centre 15.5
    np.testing.assert_allclose(out[0, 0], [c[12], c[3]], atol=1e-4)
    np.testing.assert_allclose(out[0, 1], [1.0, 1.0], atol=1e-4)


@pytest.mark.slow  # trains
def test_a_refiner_learns_to_find_a_spot_it_is_shown_off_centre():
    """Patches of a dim spot 0-5 px off centre on noise: a refiner trained for 150 steps must find
    it to well under the 2.5 px a do-nothing answer scores (measured: ~0.5 px)."""
    from fishjax.tab.refine import RefinerTrainConfig, extract_patches, train_refiner

    rng = np.random.default_rng(0)
    n = 2048
    patches, target = np.empty((n, 32, 32, 3), np.uint8), np.empty((n, 2), np.float32)
    for i in range(n):
        xy = rng.uniform(-5, 5, 2)
        img = _spot((40, 40), 19.5 + xy[0], 19.5 + xy[1], 1.5) * 120 + 60 + rng.normal(0, 8, (40, 40))
        img = np.clip(np.repeat(img[..., None], 3, 2), 0, 255).astype(np.uint8)
        patches[i] = extract_patches(img, np.array([[19.5, 19.5]]))[0]
        target[i] = xy
    data = {"patches": patches, "kind": rng.integers(0, 3, n).astype(np.int32), "target": target}
    train, test = {k: v[:1792] for k, v in data.items()}, {k: v[1792:] for k, v in data.items()}
    params = train_refiner(train, RefinerTrainConfig(steps=150, batch=64, lr=3e-3, warmup=10), progress=False)

    import jax.numpy as jnp

    from fishjax.models.refiner import KeypointRefiner
    from fishjax.tab.refine import refiner_loss

    l1 = float(
        refiner_loss(
            params,
            KeypointRefiner(),
            jnp.asarray(test["patches"]),
            jnp.asarray(test["kind"]),
            jnp.asarray(test["target"]),
        )
    )
    do_nothing = float(np.abs(test["target"]).sum(-1).mean())
    assert do_nothing > 2.0
    assert l1 < 1.0, l1


def test_the_refiner_moves_only_found_parts_near_another_robot_and_not_too_far():
    """A stand-in network returns fixed offsets: parts with score 0 stay, parts far from every other
    robot stay when near_px is set, and a correction over max_shift_px is not applied."""
    from fishjax.tab.refine import Refiner

    ref = Refiner.__new__(Refiner)
    ref.max_shift_px, ref.near_px, ref.scale = 3.0, 10.0, 1.0
    ref.offsets = lambda img, pts, kinds: np.where(kinds[:, None] == 2, [5.0, 0.0], [1.0, -1.0])
    r0 = {"keypoints": np.array([[100.0, 100, 0.9], [130, 100, 0.9], [160, 100, 0.0]]), "score": 0.9}
    # r1 lies beside r0, 6 px away; its tail is 7.8 px from r0's head-body segment (r0's placed
    # tail spans no segment)
    r1 = {"keypoints": np.array([[100.0, 106, 0.9], [130, 106, 0.9], [135, 106, 0.8]]), "score": 0.9}
    far = {"keypoints": np.array([[400.0, 300, 0.9], [430, 300, 0.9], [460, 300, 0.9]]), "score": 0.9}
    out = ref(np.zeros((480, 752, 3), np.uint8), [r0, r1, far])
    np.testing.assert_allclose(out[0]["keypoints"][:2, :2], [[101, 99], [131, 99]])  # near: moved
    np.testing.assert_allclose(out[0]["keypoints"][2], r0["keypoints"][2])  # score 0: placed, stays
    np.testing.assert_allclose(out[1]["keypoints"][2], r1["keypoints"][2])  # 5 px > max_shift: stays
    np.testing.assert_allclose(out[2]["keypoints"], far["keypoints"])  # far from the others: stays
    np.testing.assert_allclose(r0["keypoints"][0], [100.0, 100, 0.9])  # inputs not modified


BUNDLED_TAB = Path(__file__).resolve().parents[1] / "fishjax" / "weights" / "tab.msgpack"


@pytest.mark.slow
@pytest.mark.skipif(not (BUNDLED_TAB.is_file() and BUNDLED.is_file()), reason="no bundled TAB / refiner weights")
def test_the_bundled_refiner_brings_the_bundled_models_parts_closer_to_the_labels(tmp_path):
    """On unseen synthetic stills (seed 11) the refined parts are closer to their labels than TAB's
    own: median error over every matched visible part, and no robot lost or added.  A sign or axis
    error in the patches, the soft-argmax or the dihedral training would make them further."""
    from fishjax.data import load_split, read_image
    from fishjax.data.synth import SynthConfig, write_dataset
    from fishjax.runtime import enable_compilation_cache
    from fishjax.tab.predict import Predictor

    enable_compilation_cache()
    write_dataset(
        tmp_path,
        11,
        SynthConfig(train_images=0, test_images=8, train_frames=0, test_frames=0, workers=1),
        progress=False,
    )
    coco = load_split(tmp_path, "testImages")
    plain, refined = Predictor.from_file(), Predictor.from_file(refine=True)
    errs = {"plain": [], "refined": []}
    for s in coco.samples:
        img = read_image(s)
        for name, pred in (("plain", plain), ("refined", refined)):
            robots = pred.predict_images([img])[0]
            assert len(robots) == len(plain.predict_images([img])[0])
            for g in s.keypoints:
                d = [np.linalg.norm(r["keypoints"][:, :2] - g[:, :2], axis=1) for r in robots]
                best = min(d, key=lambda e: e.mean())
                if best.mean() < 10:  # a match
                    errs[name] += list(best[g[:, 2] > 0])
    plain_med, refined_med = np.median(errs["plain"]), np.median(errs["refined"])
    assert len(errs["plain"]) > 60 and len(errs["refined"]) == len(errs["plain"])
    assert refined_med < 0.85 * plain_med, (plain_med, refined_med)


def test_a_stopped_refiner_run_resumes_to_the_same_weights(tmp_path):
    """Stopped at step 10 (after its step-5 checkpoint and one at the stop) and rerun in the same
    workdir, a run ends with the weights of one that never stopped: the same batches by step and the
    optimizer state restored.  A run stopped at step 5 and not resumed ends elsewhere."""
    import jax

    from fishjax.tab.refine import RefinerTrainConfig, train_refiner

    rng = np.random.default_rng(1)
    data = {
        "patches": rng.integers(0, 255, (64, 32, 32, 3), np.uint8),
        "kind": rng.integers(0, 3, 64).astype(np.int32),
        "target": rng.normal(0, 2, (64, 2)).astype(np.float32),
    }
    cfg = RefinerTrainConfig(steps=16, batch=8, warmup=2)
    flat = lambda p: np.concatenate([np.ravel(x) for x in jax.tree.leaves(p)])  # noqa: E731
    whole = flat(train_refiner(data, cfg, progress=False))
    part = flat(train_refiner(data, cfg, workdir=tmp_path, progress=False, ckpt_every=5, until=10))
    resumed = flat(train_refiner(data, cfg, workdir=tmp_path, progress=False, ckpt_every=5))
    np.testing.assert_allclose(resumed, whole, rtol=1e-6, atol=1e-7)
    assert not np.allclose(part, whole)
    steps = [json.loads(line)["step"] for line in (tmp_path / "log.jsonl").read_text().splitlines()]
    assert steps == [10, 16]  # logged at the stop (a multiple of 50 or the end) and the end


def test_a_file_that_is_not_a_refiner_is_refused_by_name(tmp_path):
    from fishjax.tab.refine import load_refiner

    bad = tmp_path / "junk.msgpack"
    bad.write_bytes(b"not msgpack at all")
    with pytest.raises(ValueError, match="junk.msgpack: not a keypoint refiner file"):
        load_refiner(bad)
    tab = Path(__file__).resolve().parents[1] / "fishjax" / "weights" / "tab.msgpack"
    if tab.is_file():  # TAB's weights passed to --refine
        with pytest.raises(ValueError, match="not"):
            load_refiner(tab)
    params, meta = load_refiner(BUNDLED)
    assert meta["robot_length_px"] > 0


def test_predict_refines_the_bundled_tab_and_a_checkpoint_only_when_asked():
    """`fishjax predict` and `bench tab` run the bundled refiner with the bundled TAB unless told not
    to; a user's checkpoint gets a refiner only when asked (ours was trained on our synthetic robots)."""
    from fishjax.cli import build_parser
    from fishjax.cli_args import default_refine

    p = build_parser()
    cases = [
        (["predict", "d.json", "--out", "o.json"], True),
        (["predict", "d.json", "--out", "o.json", "--refine"], True),
        (["predict", "d.json", "--out", "o.json", "--checkpoint", "w"], False),
        (["predict", "d.json", "--out", "o.json", "--checkpoint", "w", "--refine"], True),
        (["predict", "d.json", "--out", "o.json", "--checkpoint", "w", "--refine", "mine.msgpack"], "mine.msgpack"),
        (["predict", "d.json", "--out", "o.json", "--no-refine"], False),
        (["bench", "tab"], True),
        (["bench", "tab", "--no-refine"], False),
        (["bench", "tab", "--refine"], True),
        (["bench", "tab", "--checkpoint", "w"], False),
    ]
    for argv, want in cases:
        assert default_refine(p.parse_args(argv)) == want, argv
