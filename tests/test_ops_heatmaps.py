"""fishjax.ops.heatmaps: Gaussian / PAF targets, peaks and sub-pixel refinement on tiny maps."""

import jax
import numpy as np
import pytest

from fishjax.ops.heatmaps import (
    REFINEMENTS,
    cell_to_px,
    find_peaks,
    keypoint_heatmaps,
    keypoint_heatmaps_jnp,
    near_other_robots,
    paf_targets,
    paf_targets_jnp,
    px_to_cell,
    sample_bilinear,
    top_k_peaks,
)

S = 4  # stride


def one(x, y, v=2):
    """One robot whose head is at (x, y); body and tail hidden."""
    return np.array([[[x, y, v], [0, 0, 0], [0, 0, 0]]], np.float32), np.array([True])


def test_cell_convention():
    # Cell 0 at stride 4 covers pixel centres 0..3: its centre is 1.5.
    assert cell_to_px(0, 4) == 1.5 and cell_to_px(2, 4) == 9.5 and cell_to_px(0, 1) == 0.0
    assert px_to_cell(9.5, 4) == 2.0
    np.testing.assert_allclose(px_to_cell(cell_to_px(np.array([0.3, 7.0]), 8), 8), [0.3, 7.0])


def test_heatmap_values():
    kps, mask = one(cell_to_px(3, S), cell_to_px(2, S))  # exactly on cell (i=2, j=3)
    hm = keypoint_heatmaps(kps, mask, (5, 6), S, sigma=4.0)
    assert hm.shape == (5, 6, 3) and hm.dtype == np.float32
    assert hm[2, 3, 0] == 1.0
    np.testing.assert_allclose(hm[2, 4, 0], np.exp(-0.5), rtol=1e-6)  # 4 px away, sigma 4 px
    np.testing.assert_allclose(hm[3, 4, 0], np.exp(-1.0), rtol=1e-6)  # 4 sqrt(2) px away
    assert np.all(hm[..., 1:] == 0)  # v = 0 points are skipped
    assert np.all(keypoint_heatmaps(kps, ~mask, (5, 6), S, 4.0) == 0)
    assert keypoint_heatmaps(np.zeros((0, 3, 3)), np.zeros((0,), bool), (5, 6), S, 4.0).shape == (5, 6, 3)


def test_heatmap_max_not_sum():
    kps = np.array([[[5.5, 5.5, 2]] * 3, [[9.5, 5.5, 2]] * 3], np.float32)
    hm = keypoint_heatmaps(kps, np.array([True, True]), (4, 4), S, 4.0)
    assert hm[1, 1, 0] == 1.0 and hm[1, 2, 0] == 1.0  # each robot's own peak stays 1
    np.testing.assert_allclose(hm[0, 1, 0], np.exp(-0.5), rtol=1e-6)


def test_heatmaps_jnp_matches_numpy_under_jit():
    rng = np.random.default_rng(0)
    kps = np.concatenate([rng.uniform(0, 60, (2, 3, 3, 2)), rng.integers(0, 3, (2, 3, 3, 1))], -1).astype(np.float32)
    mask = np.array([[True, True, False], [True, False, False]])
    kps[1, 2, :, :2] = np.nan  # padding rows may hold NaN; they must not leak
    fn = jax.jit(keypoint_heatmaps_jnp, static_argnums=(2,))
    got = np.asarray(fn(kps, mask, (12, 16)))
    want = np.stack([keypoint_heatmaps(k, m, (12, 16)) for k, m in zip(kps, mask)])
    assert got.shape == (2, 12, 16, 3) and np.isfinite(got).all()
    np.testing.assert_allclose(got, want, atol=1e-6)


def test_near_other_robots_flags_parts_against_another_midline():
    # Robot 0 lies along y = 20 from x = 10 to 70. Robot 1's head touches its side from below
    # (3 px off the body->tail segment), its tail is 30 px away; robot 2 is far; robot 3 is padding
    # (NaN, masked) lying right on robot 0, and must not count.
    r0 = [[10, 20, 2], [40, 20, 2], [70, 20, 2]]
    r1 = [[55, 23, 2], [55, 40, 2], [55, 50, 2]]
    r2 = [[200, 200, 2], [230, 200, 2], [260, 200, 2]]
    r3 = [[np.nan, np.nan, 0]] * 3
    kps = np.array([r0, r1, r2, r3], np.float32)
    mask = np.array([True, True, True, False])
    near = np.asarray(jax.jit(near_other_robots, static_argnums=2)(kps, mask, 5.0))
    want = np.zeros((4, 3), bool)
    want[1, 0] = True  # robot 1's head
    want[0, 1] = False  # robot 0's body (40, 20) is 15 px from robot 1's head->body segment
    np.testing.assert_array_equal(near, want)
    kps[1, 0, 2] = 0  # the head hidden: no point and no segments of it
    assert not np.asarray(near_other_robots(kps, mask, 5.0)).any()
    # A robot is never near itself, however it bends; a batch axis is fine.
    bent = np.array([[[10, 10, 2], [30, 10, 2], [12, 12, 2]]], np.float32)
    assert not np.asarray(near_other_robots(bent[None], np.array([[True]]), 5.0)).any()


def test_paf_single_limb():
    # Head on cell (2, 1), body on cell (2, 6): a horizontal limb along row 2.
    kps = np.array([[[cell_to_px(1, S), 9.5, 2], [cell_to_px(6, S), 9.5, 2], [0, 0, 0]]], np.float32)
    paf, count = paf_targets(kps, np.array([True]), (5, 9), S, limb_width=3.0, return_count=True)
    assert paf.shape == (5, 9, 4) and count.shape == (5, 9, 2)
    on = np.zeros((5, 9), bool)
    on[2, 1:7] = True  # within 3 px: the row itself, from a to b (the caps reach no other centre)
    np.testing.assert_array_equal(count[..., 0] > 0, on)
    np.testing.assert_allclose(paf[on][:, :2], np.tile([1.0, 0.0], (on.sum(), 1)))
    assert np.all(paf[~on] == 0) and np.all(paf[..., 2:] == 0)  # tail hidden: no body->tail limb


def test_paf_overlap_is_averaged():
    a, b = [cell_to_px(1, S), 9.5, 2], [cell_to_px(5, S), 9.5, 2]
    c, d = [cell_to_px(3, S), cell_to_px(0, S), 2], [cell_to_px(3, S), cell_to_px(4, S), 2]
    kps = np.array([[a, b, [0, 0, 0]], [c, d, [0, 0, 0]]], np.float32)  # a cross at cell (2, 3)
    paf, count = paf_targets(kps, np.array([True, True]), (5, 7), S, limb_width=3.0, return_count=True)
    assert count[2, 3, 0] == 2
    np.testing.assert_allclose(paf[2, 3, :2], [0.5, 0.5])  # mean of (1, 0) and (0, 1)
    np.testing.assert_allclose(paf[2, 1, :2], [1.0, 0.0])
    np.testing.assert_allclose(paf[0, 3, :2], [0.0, 1.0])


def test_paf_jnp_matches_numpy_under_jit():
    rng = np.random.default_rng(1)
    kps = np.concatenate([rng.uniform(0, 60, (2, 4, 3, 2)), np.full((2, 4, 3, 1), 2.0)], -1).astype(np.float32)
    kps[0, 1, 2, 2] = 0
    mask = np.array([[True, True, True, False], [True, True, False, False]])
    fn = jax.jit(lambda k, m: paf_targets_jnp(k, m, (12, 16), return_count=True))
    paf, count = fn(kps, mask)
    for bi in range(2):
        want_paf, want_count = paf_targets(kps[bi], mask[bi], (12, 16), return_count=True)
        np.testing.assert_allclose(np.asarray(paf[bi]), want_paf, atol=1e-5)
        np.testing.assert_array_equal(np.asarray(count[bi]), want_count)


def test_find_peaks_basic():
    kps = np.array([[[13.2, 10.9, 2]] * 3, [[41.7, 30.1, 2]] * 3], np.float32)
    hm = keypoint_heatmaps(kps, np.array([True, True]), (12, 16), S, 4.0)[..., 0]
    p = find_peaks(hm, threshold=0.1, nms_radius=1, stride=S)
    assert p.shape == (2, 3)
    np.testing.assert_allclose(np.sort(p[:, 0]), [13.2, 41.7], atol=1e-4)
    np.testing.assert_allclose(p[:, 2], 1.0, atol=1e-4)  # the fitted height, not the cell's value
    assert find_peaks(hm, threshold=0.1, refine="none")[:, 2].min() < 0.95  # the cells' values
    assert np.all(np.diff(p[:, 2]) <= 0)  # by score, descending
    assert find_peaks(hm, threshold=1.0).shape == (0, 3)


def test_find_peaks_tie_gives_one_peak():
    # Exactly half-way between cells j=2 and j=3: two equal cells, one peak at the true place.
    hm = keypoint_heatmaps(*one(cell_to_px(2.5, S), cell_to_px(2, S)), (5, 6), S, 4.0)[..., 0]
    assert hm[2, 2] == hm[2, 3]
    p = find_peaks(hm, 0.1)
    assert len(p) == 1
    np.testing.assert_allclose(p[0, :2], [cell_to_px(2.5, S), cell_to_px(2, S)], atol=1e-4)


@pytest.mark.parametrize("x,y", [(0.0, 0.0), (-0.4, 1.0), (63.4, 47.3), (1.2, 46.0)])
def test_find_peaks_at_the_border_is_exact(x, y):
    # The peak falls on a border cell: the one-sided 3-point fit must still be exact.
    hm = keypoint_heatmaps(*one(x, y), (12, 16), S, 4.0)[..., 0]
    p = find_peaks(hm, 0.1)
    assert len(p) == 1
    np.testing.assert_allclose(p[0, :2], [x, y], atol=1e-3)


def refinement_errors(method, sigma_px, noise, n=200, seed=0):
    """Errors in cells of `method` on Gaussians at random sub-cell positions, optional noise."""
    rng = np.random.default_rng(seed)
    errs = []
    for _ in range(n):
        xy = cell_to_px(5 + rng.uniform(-0.5, 0.5, size=2), S)
        hm = keypoint_heatmaps(*one(*xy), (11, 11), S, sigma_px)[..., 0]
        hm = hm + noise * rng.standard_normal(hm.shape).astype(np.float32)
        errs.append(np.linalg.norm(find_peaks(hm, 0.3, 1, S, method)[0, :2] - xy) / S)
    return np.array(errs)


def test_refinement_comparison_log_parabola_wins():
    """Log-space parabola vs raw parabola vs 3x3 centroid (and none), sigma = 1 cell.

    Clean: log-parabola is exact (the log of a Gaussian is a quadratic); the others are biased
    towards the cell centre. With noise (0.02 of the peak) it stays the best.
    """
    clean = {m: refinement_errors(m, 4.0, 0.0) for m in REFINEMENTS}
    noisy = {m: refinement_errors(m, 4.0, 0.02) for m in REFINEMENTS}
    assert clean["log_parabola"].max() < 1e-3  # well below 0.1 cell
    assert clean["parabola"].mean() > 0.03 and clean["centroid"].mean() > 0.1 and clean["none"].mean() > 0.3
    assert noisy["log_parabola"].mean() < 0.05
    for m in ("parabola", "centroid", "none"):
        assert noisy["log_parabola"].mean() < noisy[m].mean()
    # A narrower and a wider Gaussian: still exact when clean.
    assert refinement_errors("log_parabola", 3.0, 0.0, n=50).max() < 1e-3
    assert refinement_errors("log_parabola", 6.0, 0.0, n=50).max() < 1e-3


def test_top_k_peaks_matches_find_peaks():
    kps = np.array(
        [[[13.2, 10.9, 2], [30.0, 12.0, 2], [50.3, 40.6, 2]], [[41.7, 30.1, 2], [0.4, 44.8, 2], [0, 0, 0]]], np.float32
    )
    hm = keypoint_heatmaps(kps, np.array([True, True]), (12, 16), S, 4.0)
    got = np.asarray(jax.jit(top_k_peaks, static_argnums=(1,))(hm[None], 4))
    assert got.shape == (1, 3, 4, 3)
    for k in range(3):
        want = find_peaks(hm[..., k], threshold=0.0)
        valid = got[0, k, :, 2] > 0.0
        assert valid.sum() == len(want)
        g = got[0, k, valid]
        np.testing.assert_allclose(g[np.argsort(g[:, 0])], want[np.argsort(want[:, 0])], atol=1e-4)
    assert np.isneginf(got[0, 2, -1, 2])  # only 1 peak in the tail channel: padding slots -inf


def test_sample_bilinear_on_a_ramp():
    jj, ii = np.meshgrid(np.arange(6.0), np.arange(4.0))
    grid = np.stack([jj, 10 * ii], -1)  # (4, 6, 2): value = cell coordinates (x, 10 y)
    xy = np.array([[cell_to_px(2.25, S), cell_to_px(1.5, S)], [-5.0, 100.0]])
    np.testing.assert_allclose(sample_bilinear(grid, xy, S), [[2.25, 15.0], [0.0, 30.0]])  # off-map: edge
