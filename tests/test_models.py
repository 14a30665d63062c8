"""TAB and its parts on tiny configs: shapes, strides, ablations, parameter groups, gradients.

XLA:CPU compiles slowly, so the tiny TAB is compiled three times only (init, eval apply, one train
step); everything else about shapes is checked with jax.eval_shape, which traces without compiling.
"""

import flax.linen as nn
import jax
import jax.numpy as jnp
import numpy as np
import optax
import pytest
from jax import lax

from fishjax.models import TABConfig, fit_anchors, make_tab, param_groups
from fishjax.models.depthwise import DepthwiseConv, depthwise_conv
from fishjax.models.efficientnet import VARIANTS, EfficientNet, PatchConv, round_filters

H, W = 64, 96  # tiny input: strides 8/16/32 give 8x12, 4x6, 2x3


def tiny(**kw):
    # no MBConv blocks in the detector paths: a third less to compile (b0 traces them below)
    kw = {"detector_features": (32, 16, 8), "detector_blocks": 0, "estimator_features": (16, 8, 8), **kw}
    return make_tab(TABConfig(backbone="tiny", input_hw=(H, W), **kw))


def normal(seed, shape):
    """Test inputs from numpy: an eager jax.random draw would compile a kernel per shape."""
    return jnp.asarray(np.random.default_rng(seed).standard_normal(shape), jnp.float32)


@pytest.fixture(scope="module")
def x():
    return jnp.asarray(np.random.default_rng(0).uniform(size=(2, H, W, 3)), jnp.float32)


@pytest.fixture(scope="module")
def full(x):
    """Tiny TAB with stochastic depth (which adds no parameters) and its initial variables."""
    tab = tiny(drop_path_rate=0.5)
    return tab, jax.jit(tab.init)(jax.random.key(1), x)


def shapes(tab, x):
    """(variables, eval outputs) as ShapeDtypeStructs: traced, never compiled."""
    variables = jax.eval_shape(tab.init, jax.random.key(1), x)
    return variables, jax.eval_shape(lambda v, x: tab.apply(v, x)[0], variables, x)


def grouped_conv(x, kernel, stride):
    return lax.conv_general_dilated(
        x, kernel, (stride, stride), "SAME", dimension_numbers=("NHWC", "HWIO", "NHWC"), feature_group_count=x.shape[-1]
    )


@pytest.mark.parametrize(
    "hw, k, stride",
    [((9, 13), 3, 1), ((8, 12), 5, 1), ((8, 12), 3, 2), ((9, 13), 5, 2), ((9, 13), 3, 2), ((7, 6), 5, 2)],
)
def test_depthwise_equals_grouped_conv(hw, k, stride):
    """Values and gradients (input and kernel) on odd and even sizes, both strides and kernels."""
    x = normal(0, (2, *hw, 6))
    kernel = normal(1, (k, k, 1, 6))
    ct = normal(2, (2, -(-hw[0] // stride), -(-hw[1] // stride), 6))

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


def test_depthwise_and_patch_conv_are_drop_ins_for_nn_conv():
    x = normal(0, (1, 10, 7, 4))
    grouped = nn.Conv(4, (5, 5), 2, padding="SAME", feature_group_count=4)
    dense = nn.Conv(6, (3, 3), 2, padding="SAME", use_bias=False)
    depthwise, patch = DepthwiseConv((5, 5), 2, use_bias=True), PatchConv(6, 3, 2)
    v_grouped = {"params": {"kernel": normal(1, (5, 5, 1, 4)), "bias": normal(2, (4,))}}
    v_dense = {"params": {"kernel": normal(3, (3, 3, 4, 6))}}
    for mine, ref, v in ((depthwise, grouped, v_grouped), (patch, dense, v_dense)):
        shape = jax.tree.map(jnp.shape, jax.eval_shape(mine.init, jax.random.key(1), x))
        assert shape == jax.tree.map(jnp.shape, jax.eval_shape(ref.init, jax.random.key(1), x))
        assert shape == jax.tree.map(jnp.shape, v)
        y, y_ref = jax.jit(lambda v, x, mine=mine, ref=ref: (mine.apply(v, x), ref.apply(v, x)))(v, x)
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
    # objectness starts at the prior (1 %): the predictor's kernel is small, its bias the logit
    obj = jax.nn.sigmoid(out["yolo"][0][..., 4])
    assert 0.003 < float(jnp.median(obj)) < 0.03


def test_init_draws_the_intended_scales(full, x):
    tab, variables = full
    p = variables["params"]["backbone"]
    kernel = p["MBConv_1"]["ConvBN_0"]["Dense_0"]["kernel"]  # 1x1 expand (8, 16): He over fan-out
    assert abs(float(jnp.std(kernel)) / np.sqrt(2 / kernel.shape[-1]) - 1) < 0.25
    dw = p["MBConv_1"]["DepthwiseConv_0"]["kernel"]  # (3, 3, 1, 16): He over the 9 taps
    assert abs(float(jnp.std(dw)) / np.sqrt(2 / 9) - 1) < 0.25
    assert not np.allclose(p["MBConv_1"]["Project_0"]["kernel"][:4, :4], p["MBConv_2"]["Project_0"]["kernel"][:4, :4])
    again = jax.jit(tab.init)(jax.random.key(1), x)
    jax.tree.map(np.testing.assert_array_equal, again, variables)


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
    _, out = shapes(tiny(heatmap_stride=8, detector=False), x)
    assert out["heatmaps"].shape == (2, H // 8, W // 8, 3)


@pytest.mark.slow  # full-size TAB
def test_estimator_skips_start_at_zero_so_grown_weights_compute_the_same(full, x):
    from fishjax.tab.train import _grow

    tab, variables = full
    grown_tab = tiny(drop_path_rate=0.5, estimator_skips=(16, 8, 4))
    fresh = jax.tree.map(lambda s: np.zeros(s.shape, s.dtype), jax.eval_shape(grown_tab.init, jax.random.key(1), x))
    est = fresh["params"]["estimator"]
    assert [est[f"skip{s}"]["kernel"].shape[-1] for s in (16, 8, 4)] == [16, 8, 8]  # the stages' widths
    grown = _grow(variables, fresh)
    before, after = tab.apply(variables, x)[0], grown_tab.apply(grown, x)[0]
    np.testing.assert_allclose(after["heatmaps"], before["heatmaps"], atol=1e-6)
    np.testing.assert_allclose(after["pafs"], before["pafs"], atol=1e-6)
    # a nonzero skip does reach the heatmaps
    grown["params"]["estimator"]["skip8"]["kernel"] = normal(3, est["skip8"]["kernel"].shape)
    assert not np.allclose(grown_tab.apply(grown, x)[0]["heatmaps"], before["heatmaps"], atol=1e-3)
    with pytest.raises(ValueError, match="beyond the estimator skips"):
        _grow({"params": {}}, fresh)
    with pytest.raises(ValueError, match="estimator_skips must be"):
        TABConfig(backbone="tiny", heatmap_stride=8, estimator_skips=(4,))
    # one spelling, whatever the order or form given, and it survives the weights file's JSON
    from fishjax.tab.weights import model_config_from_json, model_config_to_json

    assert (
        TABConfig(estimator_skips=[8, 16, 8]).estimator_skips
        == (16, 8)
        == TABConfig(estimator_skips=(16, 8)).estimator_skips
    )
    assert TABConfig(estimator_skips=4).estimator_skips == (4,)
    cfg = TABConfig(estimator_skips=(16, 8, 4))
    assert model_config_from_json(model_config_to_json(cfg)) == cfg


def test_growth_takes_added_estimator_skips_only(full, x):
    from fishjax.tab.train import _grow, _grown

    _, variables = full
    other = tiny(estimator_features=(16, 8, 4), estimator_skips=(8,))  # a skip, and a narrower last stage
    fresh = jax.tree.map(lambda s: np.zeros(s.shape, s.dtype), jax.eval_shape(other.init, jax.random.key(1), x))
    with pytest.raises(ValueError, match=r"cannot grow these weights: .*estimator.* is \("):
        _grow(variables, fresh)
    base, skips = TABConfig(backbone="tiny"), TABConfig(backbone="tiny", estimator_skips=(16, 8))
    assert _grown(base, skips) and not _grown(skips, base) and not _grown(skips, skips)
    assert not _grown(skips, TABConfig(backbone="tiny", estimator_skips=(8, 4)))  # drops 16: another model


def test_weights_configs_naming_removed_options_load_when_off_and_are_refused_when_on(tmp_path):
    """Files written before `head_kernel` .. `estimator_cascade` were deleted name them with their
    values: those that were off load as the same model, any that was on is refused, by name, with the
    commit that still has it, also through `load_weights` (with the file's path)."""
    import json

    from flax import serialization

    from fishjax.tab.weights import (
        REMOVED_AT,
        REMOVED_OPTIONS,
        load_weights,
        model_config_from_json,
        model_config_to_json,
    )

    cfg = TABConfig(backbone="tiny", estimator_skips=(8,))
    old = dict(model_config_to_json(cfg), **REMOVED_OPTIONS)
    assert set(REMOVED_OPTIONS).isdisjoint(model_config_to_json(cfg))  # new files no longer name them
    assert model_config_from_json(old) == cfg
    on = dict(head_kernel=3, keypoint_offsets=True, offset_residual=True, offset_kernel=3, estimator_refine=True)
    for name, value in dict(on, estimator_cascade=2).items():
        with pytest.raises(ValueError, match=rf"{name}={json.dumps(value)}: .*commit {REMOVED_AT} still has it"):
            model_config_from_json(dict(old, **{name: value}))
    path = tmp_path / "old.msgpack"
    payload = {"config": json.dumps(dict(old, keypoint_offsets=True)), "params": {}, "batch_stats": {}}
    path.write_bytes(serialization.msgpack_serialize(payload))
    with pytest.raises(ValueError, match=rf"old.msgpack: .*keypoint_offsets=true.*{REMOVED_AT}"):
        load_weights(path)


def test_rejects_bad_inputs_and_configs(full):
    tab, variables = full
    with pytest.raises(ValueError, match="multiples of 32"):
        tab.apply(variables, jnp.zeros((1, 70, 96, 3)))
    with pytest.raises(ValueError, match="detector, the estimator"):
        TABConfig(detector=False, estimator=False)
    with pytest.raises(ValueError, match="9 anchors"):
        TABConfig(anchors=((10, 10),) * 6)


@pytest.mark.slow  # full-size TAB train step
def test_jit_train_step_frozen_detector_and_stochastic_depth(full, x):
    """One jitted SGD step on a dummy loss in train mode: gradients are finite; the detector, frozen
    by an optax mask (TAB-f-D), stays put while the backbone moves; batch stats update; the
    stochastic-depth key changes the loss and the same key gives the same loss."""
    tab, variables = full
    params, stats = variables["params"], variables["batch_stats"]
    tx = optax.multi_transform(
        {"backbone": optax.sgd(0.1), "estimator": optax.sgd(0.1), "detector": optax.set_to_zero()}, param_groups(params)
    )
    opt_state = tx.init(params)

    @jax.jit
    def step(params, stats, opt_state, x, key):
        def loss_fn(p):
            out, aux = tab.apply({"params": p, "batch_stats": stats}, x, train=True, key=key)
            return sum(jnp.mean(jnp.square(v)) for v in jax.tree.leaves(out)), aux

        (loss, aux), grads = jax.value_and_grad(loss_fn, has_aux=True)(params)
        updates, opt_state = tx.update(grads, opt_state, params)
        return optax.apply_updates(params, updates), aux, loss, grads

    new, aux, loss, grads = step(params, stats, opt_state, x, jax.random.key(2))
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

    # a block is dropped per sample with p = 0.2 here: over 6 keys the losses cannot all agree
    losses = {float(step(params, stats, opt_state, x, jax.random.key(k))[2]) for k in range(3, 9)}
    assert len(losses) > 1
    assert float(step(params, stats, opt_state, x, jax.random.key(2))[2]) == float(loss)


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
    channels, blocks = {}, {}
    for name in ("b0", "b4", "b0_lite"):
        feats, variables = jax.eval_shape(
            lambda x, name=name: EfficientNet(VARIANTS[name]).init_with_output(jax.random.key(0), x, False), x
        )
        channels[name] = [f.shape[-1] for f in feats]
        blocks[name] = sum(k.startswith("MBConv") for k in variables["params"])
        assert [f.shape[1] for f in feats] == [8, 4, 2]
    assert channels["b0"] == [40, 112, 320] and channels["b4"] == [56, 160, 448]
    assert channels["b0_lite"] == [24, 56, 160]
    assert blocks["b0"] == blocks["b0_lite"] == 16 and blocks["b4"] == 32


def test_fit_anchors_recovers_clusters():
    rng = np.random.default_rng(0)
    true = np.array([[8, 8], [14, 40], [40, 14], [20, 20], [30, 60], [60, 30], [40, 40], [70, 90], [90, 70]], float)
    boxes = np.concatenate([c * rng.uniform(0.95, 1.05, (200, 2)) for c in true])
    anchors = fit_anchors(boxes, k=9, seed=0)
    assert anchors.shape == (9, 2) and anchors.dtype == np.float32
    assert np.all(np.diff(anchors.prod(1)) >= 0)  # sorted by area
    err = np.abs(anchors[None] - true[:, None]).max(-1) / true[:, None].max(-1)
    assert err.min(1).max() < 0.06  # every true cluster has an anchor within 6 %
    np.testing.assert_array_equal(anchors, fit_anchors(boxes, k=9, seed=0))
    with pytest.raises(ValueError):
        fit_anchors(boxes[:5])
