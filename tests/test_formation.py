"""Circle formation: geometry with known answers, env contract, baseline holds a formation, PPO runs,
`formation eval` end to end on two starts."""

import json

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from fishjax.formation import env as E


def _on_circle(angles_deg, params, psi=0.0):
    th = np.deg2rad(np.asarray(angles_deg, np.float32))
    c = np.asarray(params.centre_m, np.float32)
    pos = c + params.radius_m * np.stack([np.cos(th), np.sin(th)], -1)
    return jnp.concatenate([jnp.asarray(pos), jnp.asarray(th + np.pi / 2 + psi)[:, None]], -1)


def test_circle_geometry_known_answer():
    p = E.make_params("none")
    geo = jax.jit(E.circle_geometry)(_on_circle([10.0, 190.0, 100.0], p), p)  # one compile beats op-by-op
    # Swimming direction = increasing angle: robot 0 (10 deg) has robot 2 (100 deg) ahead, robot 1 behind.
    np.testing.assert_allclose(np.rad2deg(geo["gap_ahead"]), [90.0, 180.0, 90.0], atol=1e-3)
    np.testing.assert_allclose(np.rad2deg(geo["gap_behind"]), [180.0, 90.0, 90.0], atol=1e-3)
    np.testing.assert_array_equal(np.asarray(geo["rank"]), [0, 2, 1])
    np.testing.assert_allclose(geo["rho"], p.radius_m, atol=1e-5)
    np.testing.assert_allclose(geo["psi"], 0.0, atol=1e-5)


def test_assignment_picks_the_fitting_sequence_and_errors_vanish():
    p = E.make_params("none")
    pose = _on_circle([10.0, 190.0, 100.0], p)  # gaps ahead by rank: 90, 90, 180: isosceles right

    @jax.jit
    def run(pose):
        geo = E.circle_geometry(pose, p)
        assign = E.best_assignment(geo, 1, jnp.int32(0), p.replace(assign_margin=0.0))
        return geo, E.desired_gaps(geo, 1, assign, 3)

    geo, (des_a, des_b) = run(pose)
    np.testing.assert_allclose(des_a, geo["gap_ahead"], atol=1e-5)
    np.testing.assert_allclose(des_b, geo["gap_behind"], atol=1e-5)


def test_reset_step_contract_and_vmap():
    p = E.make_params("full")
    keys = jax.random.split(jax.random.key(0), 4)
    obs, s = jax.jit(jax.vmap(E.reset, in_axes=(0, None)))(keys, p)
    assert obs.shape == (4, 3, E.OBS_DIM)
    step = jax.jit(jax.vmap(E.step_auto, in_axes=(0, 0, 0, None)))
    obs2, s2, r, term, trunc, info = step(keys, s, jnp.zeros((4, 3, 2)), p)
    assert obs2.shape == obs.shape and r.shape == (4, 3) and term.shape == (4,) and trunc.shape == (4,)
    assert term.dtype == bool and trunc.dtype == bool and info["final_obs"].shape == obs.shape
    assert np.all(np.isfinite(np.asarray(obs2))) and np.all(np.isfinite(np.asarray(r)))
    assert np.all(np.asarray(s2.t) == 1)
    # A world past its time limit is truncated (not terminated) and starts again.
    s_late = s.replace(t=s.phase_start[:, -1] - 1)
    _, s3, _, term, trunc, _ = step(keys, s_late, jnp.zeros((4, 3, 2)), p)
    assert np.all(np.asarray(trunc)) and not np.any(np.asarray(term)) and np.all(np.asarray(s3.t) == 0)
    # The schedule switches formation every phase.
    f = np.asarray(s.formation)
    assert np.all(f[:, 1:] != f[:, :-1])


def test_cli_eval_baseline_reaches_the_noise_free_targets_after_a_switch(capsys):
    """End to end: `formation eval --json` on 2 random starts; after a switch the baseline holds the
    noise-free targets (2 cm, 2 deg) in the settled part."""
    import argparse

    from fishjax.formation import cli

    parser = argparse.ArgumentParser()
    cli.add_parser(parser.add_subparsers(dest="command"))
    args = parser.parse_args(["formation", "eval", "--json", "--starts", "2", "--controller", "baseline",
                              "--noise", "none"])
    assert cli.main(args) == 0
    rows = json.loads(capsys.readouterr().out)
    assert [r["formation"] for r in rows] == list(E.FORMATIONS)
    assert {"controller", "noise", "radius_rmse_m", "gap_rmse_deg", "converge_s", "collisions"} <= set(rows[0])
    for r in rows[1:]:
        assert r["radius_rmse_m"] < 0.02 and r["gap_rmse_deg"] < 2.0 and r["converge_s"] < 15.0, r


def test_phase_metrics_known_answer():
    from fishjax.formation.evaluate import phase_metrics

    p = E.make_params("none", eval_schedule=True, first_phase_s=(1.0, 1.0), next_phase_s=(1.0, 1.0))
    t = 75  # 3 phases of 25 steps
    er = np.zeros((2, t, 3))
    er[0, :, 1] = 0.03  # world 0, robot 1: 3 cm off all the time
    eg = np.zeros((2, t, 3))
    eg[1, :10, :] = 1.0  # world 1 starts far off in gap, converges after 10 steps
    contact = np.zeros((2, t, 3), bool)
    contact[1, 3:6, 0] = True  # one contact onset
    out = dict(radius_err_m=er, gap_err_rad=eg, contact=contact, phase=np.tile(np.repeat(np.arange(3), 25), (2, 1)))
    rows = phase_metrics(out, p, settle_s=0.4)
    assert rows[0]["radius_rmse_m"] == pytest.approx(0.015)  # mean over worlds of the worst robot
    assert rows[0]["collisions"] == pytest.approx(0.5)
    assert rows[0]["converge_s_p90"] > rows[1]["converge_s_p90"] == 0.0
    assert rows[0]["converged_frac"] == 1.0 or rows[0]["converged_frac"] == 0.5


def test_ppo_tiny_run_and_weights_roundtrip(tmp_path):
    from fishjax.formation import ppo

    cfg = ppo.PPOConfig(num_envs=2, num_steps=8, num_updates=2, num_minibatches=2, update_epochs=1, hidden=(8,),
                        residual_scale=0.5)
    runner, metrics = ppo.make_train(cfg)(jax.random.key(0))
    assert metrics["loss"].shape == (2,) and np.all(np.isfinite(np.asarray(metrics["loss"])))
    assert int(runner["update"]) == 2
    path = ppo.save_weights(runner["params"], tmp_path / "w.msgpack", cfg)
    net, params = ppo.load_weights(path)
    assert net.residual_scale == 0.5 and net.hidden == (8,)
    obs = jnp.zeros((3, E.OBS_DIM)).at[:, -2:].set(0.3)
    a = net.apply(params, obs, method=net.mean_action)
    assert a.shape == (3, 2) and np.all(np.abs(np.asarray(a)) <= 1.0)
    chex = jax.tree.map(lambda x, y: np.allclose(x, y), params, runner["params"])
    assert all(jax.tree.leaves(chex))
