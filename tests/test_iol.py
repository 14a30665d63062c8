"""IOL: model shapes, Gaussian NLL, windowed vs streaming rollouts, Kalman baseline, train step, resume."""

import dataclasses
import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from fishjax.config import override
from fishjax.iol.kalman import KalmanPredictor
from fishjax.iol.loss import bivariate_nll
from fishjax.iol.predictor import IOLPredictor, Jitted, load_predictor, load_weights, save_weights
from fishjax.iol.train import IOLConfig, make_train, train_iol
from fishjax.models.iol import IMAGE_WH, FusedLSTMCell, fuse_lstm_params, gaussian_px, make_model


def cv_tracks(n=4, frames=80, seed=0):
    """Constant-velocity tracks (n, frames, 3, 2) px: a rigid 3-point robot gliding in a straight line."""
    rng = np.random.default_rng(seed)
    start = rng.uniform([150, 120], [600, 360], (n, 1, 1, 2))
    vel = rng.uniform(-2.5, 2.5, (n, 1, 1, 2))
    shape = np.array([[40.0, 0.0], [0.0, 0.0], [-55.0, 0.0]])[None, None]
    t = np.arange(frames)[None, :, None, None]
    return (start + shape + vel * t).astype(np.float32)


def window_inputs(tracks_px, visible=None):
    xy = tracks_px / np.asarray(IMAGE_WH, np.float32)
    vis = np.ones(tracks_px.shape[:-1], bool) if visible is None else visible
    return {"xy": jnp.asarray(np.where(vis[..., None], xy, 0.0)), "visible": jnp.asarray(vis)}


@pytest.fixture(scope="module")
def tiny_models():
    """name -> (model, variables, jitted apply, jitted step): shared so each compiles once."""
    x = window_inputs(cv_tracks(2, 5))
    out = {}
    for name in ("tiny", "tiny_il", "tiny_ol"):
        m = make_model(name)
        out[name] = (m, m.init(jax.random.key(1), x), jax.jit(m.apply), jax.jit(m.step))
    return out


def test_shapes_all_variants(tiny_models):
    x = window_inputs(cv_tracks(3, 12))
    for name, (m, v, apply, step) in tiny_models.items():
        out = apply(v, x)
        assert out["mean"].shape == (3, 12, 3, 2) and out["std"].shape == (3, 12, 3, 2), name
        assert out["rho"].shape == (3, 12, 3) and out["active"].shape == (3, 12), name
        assert bool(jnp.all(out["std"] > 0)) and bool(jnp.all(jnp.abs(out["rho"]) < 1)), name
        assert np.allclose(out["mean"], out["ref"] + out["delta"] * m.motion_px / jnp.asarray(IMAGE_WH)), name
        carry, o1 = step(v, m.initial_carry(3), {k: a[:, 0] for k, a in x.items()})
        assert o1["mean"].shape == (3, 3, 2), name
    names = {n: set(v["params"]) for n, (m, v, _, _) in tiny_models.items()}
    assert "common_lstm" in names["tiny"] and "lstm_head" in names["tiny"]
    assert "common_lstm" not in names["tiny_il"] and "lstm_tail" in names["tiny_il"]
    assert "common_lstm" in names["tiny_ol"] and "lstm_body" not in names["tiny_ol"]
    full = make_model("iol")
    shapes = jax.eval_shape(full.init, jax.random.key(0), x)
    assert shapes["params"]["common_lstm"]["wh"].shape == (4 * 512, 512)
    assert shapes["params"]["common_lstm"]["wi"].shape == (4 * 512, 3 * 256)
    assert shapes["params"]["lstm_head"]["wh"].shape == (4 * 256, 256)
    assert shapes["params"]["fc_head"]["kernel"].shape[-1] == 128


def test_fused_lstm_cell_equals_flax_cell_with_converted_params():
    """FusedLSTMCell on fuse_lstm_params(an OptimizedLSTMCell's params) gives the flax cell's outputs,
    so weights saved in the old per-gate layout load as the same function."""
    import flax.linen as nn

    ref = nn.OptimizedLSTMCell(16)
    x = jax.random.normal(jax.random.key(1), (4, 24))
    carry = tuple(jax.random.normal(k, (4, 16)) for k in jax.random.split(jax.random.key(2)))
    old = ref.init(jax.random.key(3), carry, x)
    old = jax.tree.map(lambda a: a + 0.1 * jax.random.normal(jax.random.key(4), a.shape), old)  # non-zero biases
    (c0, h0), _ = ref.apply(old, carry, x)
    fused = {"params": fuse_lstm_params(old["params"])}
    assert set(fused["params"]) == {"wi", "wh", "b"}
    (c1, h1), out = FusedLSTMCell(16).apply(fused, carry, x)
    np.testing.assert_allclose(c1, c0, atol=1e-5)
    np.testing.assert_allclose(h1, h0, atol=1e-5)
    np.testing.assert_array_equal(out, h1)
    # A whole model tree: only the LSTM sub-trees change.
    tree = {"fc_head": {"kernel": np.ones((6, 8))}, "common_lstm": old["params"]}
    conv = fuse_lstm_params(tree)
    assert set(conv["common_lstm"]) == {"wi", "wh", "b"}
    np.testing.assert_array_equal(conv["fc_head"]["kernel"], tree["fc_head"]["kernel"])


def test_nll_hand_computed():
    d, std, rho = jnp.array([1.0, 2.0]), jnp.array([1.0, 2.0]), jnp.array(0.5)
    # z = (1 + 1 - 2 * 0.5 * 1 * 1) / (1 - 0.25) = 4 / 3;  |Sigma| = 1 * 4 * 0.75 = 3
    expected = math.log(2 * math.pi) + 0.5 * math.log(3.0) + 0.5 * 4 / 3
    assert float(bivariate_nll(d, std, rho)) == pytest.approx(expected, rel=1e-6)
    # ... and a standard normal at its mean: log(2 pi)
    assert float(bivariate_nll(jnp.zeros(2), jnp.ones(2), jnp.zeros(()))) == pytest.approx(math.log(2 * math.pi))


def test_streaming_from_zero_equals_windowed(tiny_models):
    tracks = cv_tracks(3, 12)
    vis = np.ones((3, 12, 3), bool)
    vis[0, 5:8, 2] = False  # a hidden tail, bridged by fed-back predictions
    vis[1, :2] = False  # a row that starts late
    x = window_inputs(tracks, vis)
    for name, (m, v, apply, step) in tiny_models.items():
        win = apply(v, x)
        carry = m.initial_carry(3)
        for t in range(12):
            carry, o = step(v, carry, {k: a[:, t] for k, a in x.items()})
            np.testing.assert_allclose(o["mean"], win["mean"][:, t], atol=1e-6, err_msg=name)
        assert not bool(win["active"][1, 1]) and bool(win["active"][1, 2])
    # The two predictor forms agree while the history fits the window, and part after.
    m, v, _, _ = tiny_models["tiny"]
    stream, window = Jitted(IOLPredictor(m, v, mode="stream")), Jitted(IOLPredictor(m, v, mode="window", window=6))
    ss, sw = stream.init(3), window.init(3)
    for t in range(12):
        ss, (ms, _) = stream.step(ss, tracks[:, t], vis[:, t])
        sw, (mw, _) = window.step(sw, tracks[:, t], vis[:, t])
        if t < 6:
            np.testing.assert_allclose(ms, mw, atol=1e-4)
    assert not np.allclose(ms, mw, atol=1e-4)


def test_kalman_constant_velocity_exact():
    tracks = cv_tracks(5, 40)
    for kf, first_exact in ((KalmanPredictor(q_px2=0.0, r_px2=1e-9), 2), (KalmanPredictor(), 30)):
        p = Jitted(kf)
        s = p.init(5)
        for t in range(39):
            s, (mean, cov) = p.step(s, tracks[:, t], np.ones((5, 3), bool))
            assert mean.shape == (5, 3, 2) and cov.shape == (5, 3, 2, 2)
            if t >= first_exact:
                np.testing.assert_allclose(mean, tracks[:, t + 1], atol=2e-3)
    # Hidden frames: k-step-ahead extrapolates the line exactly.
    ahead, covs = p.predict_ahead(s, 5)
    np.testing.assert_allclose(ahead[4], tracks[:, 38] + 5 * (tracks[:, 38] - tracks[:, 37]), atol=1e-2)
    assert bool(jnp.all(covs[4, ..., 0, 0] > covs[0, ..., 0, 0]))  # uncertainty grows
    # reset forgets a robot: its prediction becomes meaningless (huge covariance)
    s = p.reset(s, np.array([True, False, False, False, False]))
    _, cov = p.predict(s)
    assert cov[0, 0, 0, 0] > 1e6 and cov[1, 0, 0, 0] < 10


def test_iol_predictor_interface(tiny_models, tmp_path):
    m, v, apply, _ = tiny_models["tiny"]
    path = save_weights(tmp_path / "w.msgpack", v, {"model": "tiny", "window": 6, "name": "t"})
    pred = Jitted(load_predictor(path, mode="stream"))
    assert pred.predictor.window == 6 and pred.predictor.model == m
    tracks = cv_tracks(3, 12)
    s = pred.init(3)
    _, cov = pred.predict(s)
    assert float(cov[..., 0, 0].min()) > 1e6  # nothing seen yet: a huge covariance
    for t in range(12):
        s, (mean, cov) = pred.step(s, tracks[:, t], np.ones((3, 3), bool))
    assert mean.shape == (3, 3, 2) and np.all(np.linalg.eigvalsh(np.asarray(cov)) > 0)
    means, covs = pred.predict_ahead(s, 4)
    assert means.shape == (4, 3, 3, 2) and covs.shape == (4, 3, 3, 2, 2)
    np.testing.assert_allclose(means[0], mean, atol=1e-5)
    mean_px, _ = gaussian_px(jax.tree.map(lambda a: a[:, -1], apply(v, window_inputs(tracks))), m)
    np.testing.assert_allclose(mean, mean_px, atol=2e-3)  # float16 weights: close, not equal


# One config for the two training tests, so that they share one compilation of the train step.
TINY_RUN = IOLConfig(
    name="t",
    model="tiny",
    window=6,
    batch_size=8,
    steps=4,
    checkpoint_every=2,
    eval_every=2,
    log_every=2,
    val_windows=16,
)


@pytest.mark.slow  # trains
def test_train_step_lowers_loss():
    trainer = make_train(TINY_RUN)
    batch = trainer.sample(0, jnp.asarray(cv_tracks(8, 60)), jax.random.key(3))
    state = trainer.init_state(jax.random.key(0))
    losses = []
    for _ in range(3):
        state, metrics = trainer.update(state, batch)
        losses.append(float(metrics["loss"]))
    assert int(state["step"]) == 3
    assert losses[1] < losses[0] and losses[2] < losses[1]


@pytest.mark.slow  # trains twice
def test_resume_restores_step(tmp_path):
    tracks = cv_tracks(8, 60)
    train_iol(dataclasses.replace(TINY_RUN, steps=2), tmp_path, progress=False, tracks=tracks, val_tracks=tracks)
    train_iol(TINY_RUN, tmp_path, progress=False, tracks=tracks, val_tracks=tracks)  # resumes at 2, runs to 4
    from fishjax.training.checkpoint import Checkpointer

    ck = Checkpointer(tmp_path, every=2)
    state, step = ck.restore_or(make_train(TINY_RUN).init_state(jax.random.key(0)))
    ck.close()
    assert step == 4 and int(state["step"]) == 4
    lines = (tmp_path / "log.jsonl").read_text()
    assert '"kind": "resume", "step": 2' in lines and '"step": 4' in lines
    assert (tmp_path / "loss.png").is_file()
    params, meta = load_weights(tmp_path / "weights.msgpack")
    assert meta["step"] == "4"
    jax.tree.map(lambda a, b: np.testing.assert_allclose(a, b, rtol=2e-3, atol=1e-4), params, state["params"])
    assert dataclasses.replace(TINY_RUN, steps=2) == override(TINY_RUN, ["steps"], 2)
