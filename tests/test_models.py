"""TAB and its parts on tiny configs: shapes, strides, ablations, parameter groups, gradients."""

import jax
import jax.numpy as jnp
import numpy as np
import optax
import pytest
from jax import lax

from fishjax.models import TABConfig, fit_anchors, make_tab, param_groups
from fishjax.models.depthwise import DepthwiseConv, depthwise_conv
from fishjax.models.efficientnet import VARIANTS, EfficientNet, round_filters

H, W = 64, 96  # tiny input: strides 8/16/32 give 8x12, 4x6, 2x3


def tiny(**kw):
    return make_tab(TABConfig(backbone="tiny", input_hw=(H, W), detector_features=(32, 16, 8),
                              estimator_features=(16, 8, 8), **kw))


@pytest.fixture(scope="module")
def x():
    return jax.random.uniform(jax.random.key(0), (2, H, W, 3))


@pytest.fixture(scope="module")
def full(x):
    tab = tiny()
    return tab, jax.jit(tab.init)(jax.random.key(1), x)


def shapes(tab, x):
    """(variables, outputs) as ShapeDtypeStructs: traced, never compiled (fast)."""
    variables = jax.eval_shape(tab.init, jax.random.key(1), x)
    return variables, jax.eval_shape(lambda v, x: tab.apply(v, x)[0], variables, x)


def grouped_conv(x, kernel, stride):
    return lax.conv_general_dilated(x, kernel, (stride, stride), "SAME", dimension_numbers=("NHWC", "HWIO", "NHWC"),
                                    feature_group_count=x.shape[-1])


@pytest.mark.parametrize("hw", [(9, 13), (8, 12), (2, 7)])
@pytest.mark.parametrize("k", [3, 5])
@pytest.mark.parametrize("stride", [1, 2])
def test_depthwise_equals_grouped_conv(hw, k, stride):
    """Values and gradients (input and kernel) on odd and even sizes, both strides."""
    key_x, key_k, key_g = jax.random.split(jax.random.key(k * 10 + stride), 3)
    x = jax.random.normal(key_x, (2, *hw, 6))
    kernel = jax.random.normal(key_k, (k, k, 1, 6))
    ct = jax.random.normal(key_g, (2, -(-hw[0] // stride), -(-hw[1] // stride), 6))

    @jax.jit
    def both(x, kernel, ct):
        def value_and_grads(conv):
            y, vjp = jax.vjp(lambda x, k_: conv(x, k_, stride), x, kernel)
            return y, vjp(ct)

        return value_and_grads(depthwise_conv), value_and_grads(grouped_conv)

    (y, grads), (ref, ref_grads) = both(x, kernel, ct)
    np.testing.assert_allclose(y, ref, rtol=1e-5, atol=1e-5)
    for g, r in zip(grads, ref_grads):
        np.testing.assert_allclose(g, r, rtol=1e-4, atol=1e-4)


def test_depthwise_module_is_a_drop_in_for_grouped_nn_conv():
    import flax.linen as nn

    x = jax.random.normal(jax.random.key(0), (1, 10, 7, 4))
    ref = nn.Conv(4, (5, 5), 2, padding="SAME", feature_group_count=4)
    mine = DepthwiseConv((5, 5), 2, use_bias=True)
    v = jax.jit(ref.init)(jax.random.key(1), x)
    assert jax.tree.map(jnp.shape, jax.eval_shape(mine.init, jax.random.key(1), x)) == jax.tree.map(jnp.shape, v)
    y, y_ref = jax.jit(lambda v, x: (mine.apply(v, x), ref.apply(v, x)))(v, x)
    np.testing.assert_allclose(y, y_ref, rtol=1e-5, atol=1e-5)


def test_round_filters_matches_reference():
    assert [round_filters(n, 1.4) for n in (32, 16, 24, 40, 80, 112, 192, 320)] == [48, 24, 32, 56, 112, 160, 272, 448]
    assert round_filters(32, 1.1) == 32 and round_filters(40, 1.2) == 48


def test_outputs_shapes_and_strides(full, x):
    tab, variables = full
    out, aux = jax.jit(lambda v, x: tab.apply(v, x, train=False))(variables, x)
    assert aux == {}
    assert set(out) == {"yolo", "heatmaps", "pafs"}
    for p, s in zip(out["yolo"], (8, 16, 32)):
        assert p.shape == (2, H // s, W // s, 3, 5) and p.dtype == jnp.float32
    assert out["heatmaps"].shape == (2, H // 4, W // 4, 3)
    assert out["pafs"].shape == (2, H // 4, W // 4, 4)
    assert all(np.all(np.isfinite(a)) for a in jax.tree.leaves(out))


def test_param_groups_and_ablations(full, x):
    tab, variables = full
    assert set(variables["params"]) == set(variables["batch_stats"]) == {"backbone", "detector", "estimator"}
    labels = param_groups(variables["params"])
    assert jax.tree.structure(labels) == jax.tree.structure(variables["params"])
    for name in ("backbone", "detector", "estimator"):
        assert set(jax.tree.leaves(labels[name])) == {name}

    v, out = shapes(tiny(detector=False), x)  # TAB-w/o-D
    assert set(v["params"]) == {"backbone", "estimator"} and set(out) == {"heatmaps", "pafs"}
    v, out = shapes(tiny(estimator=False), x)  # TAB-w/o-E
    assert set(v["params"]) == {"backbone", "detector"} and set(out) == {"yolo"}
    assert [p.shape for p in out["yolo"]] == [(2, H // s, W // s, 3, 5) for s in (8, 16, 32)]


def test_heatmap_stride_option(x):
    _, out = shapes(tiny(heatmap_stride=2), x)
    assert out["heatmaps"].shape == (2, H // 2, W // 2, 3) and out["pafs"].shape == (2, H // 2, W // 2, 4)
    _, out = shapes(tiny(heatmap_stride=8), x)
    assert out["heatmaps"].shape == (2, H // 8, W // 8, 3)


def test_rejects_inputs_not_multiple_of_32(full):
    tab, variables = full
    with pytest.raises(ValueError):
        tab.apply(variables, jnp.zeros((1, 70, 96, 3)))


def test_jit_grad_and_frozen_detector(full, x):
    """One jitted SGD step on a dummy loss, in train mode; the detector frozen by an optax mask
    stays put (TAB-f-D) while the backbone moves, and the batch stats are updated."""
    tab, variables = full
    params, stats = variables["params"], variables["batch_stats"]
    tx = optax.multi_transform({"backbone": optax.sgd(0.1), "estimator": optax.sgd(0.1),
                                "detector": optax.set_to_zero()}, param_groups(params))
    opt_state = tx.init(params)

    @jax.jit
    def step(params, stats, opt_state, x):
        def loss_fn(p):
            out, aux = tab.apply({"params": p, "batch_stats": stats}, x, train=True)
            return sum(jnp.mean(jnp.square(v)) for v in jax.tree.leaves(out)), aux

        (loss, aux), grads = jax.value_and_grad(loss_fn, has_aux=True)(params)
        updates, opt_state = tx.update(grads, opt_state, params)
        return optax.apply_updates(params, updates), aux, loss, grads

    new, aux, loss, grads = step(params, stats, opt_state, x)
    assert np.isfinite(float(loss))
    assert all(np.all(np.isfinite(g)) for g in jax.tree.leaves(grads))
    assert all(float(jnp.abs(g).max()) > 0 for g in jax.tree.leaves(grads["detector"]["pred0"]))
    jax.tree.map(np.testing.assert_array_equal, new["detector"], params["detector"])
    moved = jax.tree.map(lambda a, b: bool(jnp.any(a != b)), new["backbone"], params["backbone"])
    assert any(jax.tree.leaves(moved))
    assert set(aux) == {"batch_stats"}
    assert jax.tree.structure(aux["batch_stats"]) == jax.tree.structure(stats)
    changed = jax.tree.map(lambda a, b: bool(jnp.any(a != b)), aux["batch_stats"], stats)
    assert all(jax.tree.leaves(changed))


def test_stochastic_depth_uses_the_key(full, x):
    variables = full[1]  # stochastic depth adds no parameters
    tab = tiny(drop_path_rate=0.5)
    apply = jax.jit(lambda v, x, key: tab.apply(v, x, train=True, key=key)[0]["heatmaps"])
    a, b = apply(variables, x, jax.random.key(2)), apply(variables, x, jax.random.key(3))
    assert not np.allclose(a, b)
    np.testing.assert_array_equal(a, apply(variables, x, jax.random.key(2)))


def test_b0_builds_at_full_size():
    x = jax.ShapeDtypeStruct((1, 288, 416, 3), jnp.float32)
    variables, out = shapes(make_tab(TABConfig(backbone="b0")), x)
    n_params = sum(np.prod(a.shape) for a in jax.tree.leaves(variables["params"]))
    n_backbone = sum(np.prod(a.shape) for a in jax.tree.leaves(variables["params"]["backbone"]))
    print(f"TAB-b0 params: {n_params / 1e6:.2f} M (backbone {n_backbone / 1e6:.2f} M)")
    assert 3.0e6 < n_backbone < 4.5e6  # EfficientNet-B0 without its 1280-channel top: ~3.6 M
    assert [p.shape for p in out["yolo"]] == [(1, 36, 52, 3, 5), (1, 18, 26, 3, 5), (1, 9, 13, 3, 5)]
    assert out["heatmaps"].shape == (1, 72, 104, 3) and out["pafs"].shape == (1, 72, 104, 4)


def test_backbone_variants_widen_and_deepen():
    x = jax.ShapeDtypeStruct((1, 64, 64, 3), jnp.float32)
    channels = {}
    for name in ("b0", "b4", "b0_lite"):
        feats = jax.eval_shape(lambda x: EfficientNet(VARIANTS[name]).init_with_output(jax.random.key(0), x, False)[0], x)
        channels[name] = [f.shape[-1] for f in feats]
        assert [f.shape[1] for f in feats] == [8, 4, 2]
    assert channels["b0"] == [40, 112, 320] and channels["b4"] == [56, 160, 448]
    assert channels["b0_lite"] == [24, 56, 160]


def test_fit_anchors_recovers_clusters():
    rng = np.random.default_rng(0)
    true = np.array([[8, 8], [14, 40], [40, 14], [20, 20], [30, 60], [60, 30], [40, 40], [70, 90], [90, 70]], float)
    boxes = np.concatenate([c * rng.uniform(0.95, 1.05, (200, 2)) for c in true])
    anchors = fit_anchors(boxes, k=9, seed=0)
    assert anchors.shape == (9, 2) and anchors.dtype == np.float32
    area = anchors.prod(1)
    assert np.all(np.diff(area) >= 0)
    # every true cluster has an anchor within 6 %
    err = np.abs(anchors[None] - true[:, None]).max(-1) / true[:, None].max(-1)
    assert err.min(1).max() < 0.06
    np.testing.assert_array_equal(anchors, fit_anchors(boxes, k=9, seed=0))
