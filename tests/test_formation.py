"""Circle formation: geometry with known answers, env contract, baseline holds a formation, PPO runs,
`formation eval` end to end on two starts."""

import json

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from fishjax.formation import env as E
from fishjax.formation import geometry, xla_cpu
from fishjax.formation.actions import to_action


def _on_circle(angles_deg, params, psi=0.0):
    th = np.deg2rad(np.asarray(angles_deg, np.float32))
    c = np.asarray(params.centre_m, np.float32)
    pos = c + params.radius_m * np.stack([np.cos(th), np.sin(th)], -1)
    return jnp.concatenate([jnp.asarray(pos), jnp.asarray(th + np.pi / 2 + psi)[:, None]], -1)


def test_circle_geometry_known_answer():
    p = E.make_params("none")
    geo = jax.jit(geometry.circle_geometry)(_on_circle([10.0, 190.0, 100.0], p), p)  # one compile beats op-by-op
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
        geo = geometry.circle_geometry(pose, p)
        assign = geometry.best_assignment(geo, 1, jnp.int32(0), p.replace(assign_margin=0.0))
        return geo, geometry.desired_gaps(geo, 1, assign, 3)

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


def _cli_eval_rows(capsys, *argv):
    """Rows printed by `fishjax formation eval --json ARGV...` (through the CLI's own parser)."""
    import argparse

    from fishjax.formation import cli

    parser = argparse.ArgumentParser()
    cli.add_parser(parser.add_subparsers(dest="command"))
    assert cli.main(parser.parse_args(["formation", "eval", "--json", *argv])) == 0
    return json.loads(capsys.readouterr().out)


@pytest.mark.slow  # runs the CLI: compiles the environment
def test_cli_eval_baseline_reaches_the_noise_free_targets_after_a_switch(capsys):
    """End to end: `formation eval --safety --json` on 2 random starts; after a switch the shielded
    baseline holds the noise-free targets (2 cm, 2 deg) in the settled part."""
    rows = _cli_eval_rows(capsys, "--starts", "2", "--controller", "baseline", "--noise", "none", "--safety")
    assert [r["formation"] for r in rows] == list(E.FORMATIONS)
    assert {"controller", "noise", "radius_rmse_m", "gap_rmse_deg", "converge_s", "collisions"} <= set(rows[0])
    assert all(r["safety"] is True for r in rows)
    for r in rows[1:]:
        assert r["radius_rmse_m"] < 0.02 and r["gap_rmse_deg"] < 2.0 and r["converge_s"] < 15.0, r


@pytest.mark.slow  # the bundled policy's scores
def test_cli_eval_the_shipped_from_scratch_policy_holds_every_noise_free_formation(capsys):
    """fishjax/weights/formation_policy_linear.msgpack (PPO from random weights,
    experiments/formation/ppo_linear.py) on 2 random starts, noise-free: every formation within the
    targets (2 cm, 2 deg, converged within 30 s / 15 s after a switch), no contact."""
    from pathlib import Path

    import fishjax

    weights = Path(fishjax.__file__).parent / "weights" / "formation_policy_linear.msgpack"
    rows = _cli_eval_rows(
        capsys, "--starts", "2", "--controller", "policy", "--weights", str(weights), "--noise", "none"
    )
    assert [r["formation"] for r in rows] == list(E.FORMATIONS)
    for r, limit_s in zip(rows, (30.0, 15.0, 15.0)):
        assert r["radius_rmse_m_max"] < 0.02 and r["gap_rmse_deg_max"] < 2.0, r
        assert r["converge_s_p90"] < limit_s and r["converged_frac"] == 1.0 and r["collisions"] == 0.0, r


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


def test_phase_metrics_rejects_a_settled_part_shorter_than_one_step():
    from fishjax.formation.cli import add_parser
    from fishjax.formation.evaluate import phase_metrics

    p = E.make_params("none", eval_schedule=True)
    out = dict(
        radius_err_m=np.zeros((1, 9, 3)),
        gap_err_rad=np.zeros((1, 9, 3)),
        contact=np.zeros((1, 9, 3), bool),
        phase=np.repeat(np.arange(3), 3)[None],
    )
    for settle_s in (0.0, -1.0, 0.01):  # idx[-0:] would be the whole phase
        with pytest.raises(ValueError, match="settle_s"):
            phase_metrics(out, p, settle_s=settle_s)
    import argparse

    parser = argparse.ArgumentParser()
    add_parser(parser.add_subparsers(dest="command"))
    with pytest.raises(SystemExit):
        parser.parse_args(["formation", "eval", "--vision", "--settle-s", "0"])


@pytest.mark.slow  # compiles a PPO update
def test_ppo_tiny_run_and_weights_roundtrip(tmp_path):
    from fishjax.formation import ppo

    cfg = ppo.PPOConfig(
        num_envs=2, num_steps=8, num_updates=2, num_minibatches=2, update_epochs=1, hidden=(8,), residual_scale=0.5
    )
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


def test_train_runs_exactly_num_updates_and_a_rerun_on_the_finished_run_reports_it(tmp_path, monkeypatch, capsys):
    """The chunk loop with a stub runner (no PPO): 50 updates in chunks of 20 are 20 + 20 + 10."""
    import argparse

    import fishjax.config
    from fishjax.formation import cli, ppo

    def stub_make_runner(config):
        def init(key):
            return dict(params={"params": {"log_std": jnp.zeros(2)}}, update=jnp.zeros((), jnp.int32))

        def run(r, n):
            m = {k: jnp.arange(n, dtype=jnp.float32) + r["update"] for k in ("reward", "radius_err_m", "gap_err_deg")}
            return dict(r, update=r["update"] + n), m

        return init, run

    monkeypatch.setattr(ppo, "make_runner", stub_make_runner)
    monkeypatch.setattr(ppo, "plot_curve", lambda *a, **k: None)
    cfg = ppo.PPOConfig(num_updates=50, chunk_updates=20)
    out = ppo.train_and_evaluate(cfg, tmp_path, progress=False)
    assert out["updates"] == out["updates_run"] == 50 and out["reward"] == 49.0
    steps = [json.loads(line)["step"] for line in (tmp_path / "log.jsonl").read_text().splitlines()]
    assert steps == list(range(1, 51))
    again = ppo.train_and_evaluate(cfg, tmp_path, progress=False)  # finished: nothing runs, the log's last record
    assert again["updates"] == 50 and again["updates_run"] == 0 and again["reward"] == 49.0
    monkeypatch.setattr(fishjax.config, "load_config", lambda *a, **k: cfg)
    assert cli._train(argparse.Namespace(config="x", set=[], workdir=str(tmp_path), quiet=True, json=False)) == 0
    assert "already finished at update 50" in capsys.readouterr().out


def test_linear_actor_is_affine_in_the_observation_and_roundtrips(tmp_path):
    """actor_hidden=() gives a policy mean affine in the observation (the value keeps its MLP), and
    the weights file says so."""
    from fishjax.formation import ppo

    cfg = ppo.PPOConfig(hidden=(8,), actor_hidden=())
    net = ppo.network(cfg)
    params = net.init(jax.random.key(0), jnp.zeros((1, E.OBS_DIM)))
    assert "actor_0" not in params["params"] and "critic_0" in params["params"]
    x, y = jax.random.normal(jax.random.key(1), (2, 4, E.OBS_DIM))
    mean = lambda o: net.apply(params, o)[0]  # noqa: E731
    np.testing.assert_allclose(mean(0.3 * x + 0.7 * y), 0.3 * mean(x) + 0.7 * mean(y), atol=1e-6)
    net2, params2 = ppo.load_weights(ppo.save_weights(params, tmp_path / "w.msgpack", cfg))
    assert net2.actor_hidden == () and net2.hidden == (8,)
    np.testing.assert_allclose(net2.apply(params2, x)[0], mean(x))


def _reference_step(key, state, action, params):
    """The environment step on the simulator's own `world.step` and `geometry.contacts`: the formation
    environment steps with fishjax/formation/physics.py instead, ~5x faster in `formation bench` (its
    docstring says how that was measured), and this checks that it changes no number beyond float rounding."""
    from fishjax.sim import world

    key_w, key_obs = jax.random.split(key)
    action = jnp.clip(action, -1.0, 1.0)
    act_hist = jnp.concatenate([action[None], state.act_hist[:-1]], 0)
    ws = world.step(key_w, state.world, to_action(act_hist[state.delay], state.gain, params), params.world)
    contact = geometry.contacts(ws, params)
    pose = jnp.concatenate([ws.pos, ws.heading[:, None]], -1)
    pose_hist = jnp.concatenate([pose[None], state.pose_hist[:-1]], 0)
    z = jax.random.normal(key_obs, (params.n_robots, 4))
    seen = pose_hist[state.latency] + jnp.concatenate(
        [params.pos_noise_m * z[:, :2], params.heading_noise_rad * z[:, 2:3]], -1
    )
    dropped = jax.random.uniform(jax.random.fold_in(key_obs, 1), (params.n_robots,)) < params.drop_prob
    dropped = dropped & (params.drop_prob > 0)
    obs_pose = jnp.where(dropped[:, None], state.obs_pose, seen)
    return ws, contact, obs_pose


@pytest.mark.slow  # compiles two physics steps
def test_fast_step_equals_the_reference_on_random_states():
    p = E.make_params("full")
    n_worlds = 64
    k_reset, k_pos, k_act, k_step = jax.random.split(jax.random.key(3), 4)
    _, s = jax.jit(jax.vmap(E.reset, in_axes=(0, None)))(jax.random.split(k_reset, n_worlds), p)
    # Robots crowded around the centre, at speed: many contacts, some walls.
    pos = jnp.asarray(p.centre_m) + 0.3 * jax.random.normal(k_pos, (n_worlds, 3, 2))
    s = s.replace(world=s.world.replace(pos=pos, speed=jnp.full((n_worlds, 3), 0.25)))
    a = jax.random.uniform(k_act, (n_worlds, 3, 2), minval=-1.0, maxval=1.0)
    keys = jax.random.split(k_step, n_worlds)

    @jax.jit
    def both(keys, s, a):
        ref = jax.vmap(_reference_step, in_axes=(0, 0, 0, None))(keys, s, a, p)
        new = jax.vmap(E.step, in_axes=(0, 0, 0, None))(keys, s, a, p)[1]
        return ref, new

    (ws, contact, obs_pose), new = both(keys, s, a)
    assert int(contact.sum()) > 10  # the test exercises the contact projection
    for f in ("pos", "heading", "phase", "cpg", "current", "turn_rate"):
        np.testing.assert_allclose(getattr(new.world, f), getattr(ws, f), atol=1e-5, err_msg=f)
    np.testing.assert_allclose(new.world.speed, ws.speed, atol=5e-5)  # blocked speed = dpos / dt
    np.testing.assert_array_equal(new.contact, contact)
    np.testing.assert_allclose(new.obs_pose, obs_pose, atol=1e-5)


@pytest.mark.slow  # compiles the batched and the auto-reset step
def test_step_batch_matches_step_auto_given_the_same_noise_and_resets_finished_worlds():
    p = E.make_params("full")
    n_worlds = 6
    obs, s = jax.jit(jax.vmap(E.reset, in_axes=(0, None)))(jax.random.split(jax.random.key(0), n_worlds), p)
    s = s.replace(t=s.t.at[jnp.array([1, 4])].set(s.phase_start[jnp.array([1, 4]), -1] - 1))  # 2 worlds end now
    a = jnp.full((n_worlds, 3, 2), 0.2)
    key = jax.random.key(7)
    obs2, s2, r, term, trunc, info = jax.jit(E.step_batch, static_argnames="reset_chunk")(key, s, a, p, reset_chunk=1)
    np.testing.assert_array_equal(np.asarray(trunc), [False, True, False, False, True, False])
    np.testing.assert_array_equal(np.asarray(s2.t), [1, 0, 1, 1, 0, 1])
    # The unfinished worlds took exactly `step_from_noise` on the batch's noise.
    key_noise, key_reset = jax.random.split(key)
    noise = jax.jit(E.batch_noise, static_argnums=(1, 2))(key_noise, n_worlds, 3)
    ref = jax.jit(jax.vmap(E.step_from_noise, in_axes=(0, 0, 0, None)))(noise, s, a, p)
    np.testing.assert_allclose(info["final_obs"], ref[0], atol=1e-5)
    np.testing.assert_allclose(obs2[0], ref[0][0], atol=1e-5)
    # A finished world restarts from reset(fold_in(key_reset, w)).
    obs_r, s_r = jax.jit(E.reset)(jax.random.fold_in(key_reset, 4), p)
    np.testing.assert_allclose(obs2[4], obs_r, atol=1e-5)
    np.testing.assert_allclose(s2.world.pos[4], s_r.world.pos, atol=1e-6)


def test_hash_normal_moments():
    z = np.asarray(jax.jit(lambda k: xla_cpu.hash_normal(k, (200_000,)))(jax.random.key(0)))
    assert abs(z.mean()) < 0.01 and abs(z.std() - 1.0) < 0.01 and abs((z**4).mean() - 3.0) < 0.05
    assert np.all(np.isfinite(z))
    u = np.asarray(jax.jit(xla_cpu.hash_uniform, static_argnums=1)(jax.random.key(2), (1 << 20,)))
    assert u.min() > 0.0 and u.max() < 1.0
    z2 = np.asarray(jax.jit(lambda k: xla_cpu.hash_normal(k, (200_000,)))(jax.random.key(1)))
    assert abs(np.corrcoef(z, z2)[0, 1]) < 0.01


def test_float32_atan2_is_jnp_arctan2_to_rounding():
    """xla_cpu.atan2 (a polynomial, for speed on XLA:CPU) against jnp.arctan2, signs, axes and zeros included."""
    rng = np.random.default_rng(0)
    ang, r = rng.uniform(-np.pi, np.pi, 100_000), np.exp(rng.uniform(-8, 2, 100_000))
    y, x = (r * np.sin(ang)).astype(np.float32), (r * np.cos(ang)).astype(np.float32)
    y = np.concatenate([y, np.float32([0, 0, 1, -1, 1, -1, 0, -0.0, 1e-30])])
    x = np.concatenate([x, np.float32([1, -1, 0, 0, 1, -1, 0, -1, -1])])
    got = np.asarray(jax.jit(xla_cpu.atan2)(y, x))
    np.testing.assert_allclose(got, np.asarray(jax.jit(jnp.arctan2)(y, x)), rtol=0, atol=5e-7)


def test_cheap_angle_reduction_is_exact_on_its_range():
    """xla_cpu.mod_2pi (a conditional add or subtract, for speed on XLA:CPU) equals the exact float32 reduction
    (numpy's np.mod: fmod and a sign fix-up) bit for bit on [-2 pi, 4 pi), edges included; xla_cpu.wrap on
    [-3 pi, 3 pi) lands in [-pi, pi) a whole number of 2 pi away, exactly, within an ulp of the old
    jnp.mod(a + pi, 2 pi) - pi.  xla_cpu.materialize hands back its argument."""
    rng = np.random.default_rng(1)
    two_pi = np.float32(2 * np.pi)
    x = rng.uniform(-2 * np.pi, 4 * np.pi, 1_000_000).astype(np.float32)
    x = np.concatenate(
        [
            x,
            np.float32([0.0, -0.0, two_pi, -1e-8, 2 * two_pi - 1e-6]),
            -two_pi[None],
            np.nextafter(np.float32([two_pi, -two_pi]), np.float32([0, 0])),
        ]
    )  # (XLA:CPU flushes denormals)
    np.testing.assert_array_equal(np.asarray(jax.jit(xla_cpu.mod_2pi)(x)), np.mod(x, two_pi))
    a = rng.uniform(-3 * np.pi, 3 * np.pi, 1_000_000).astype(np.float32)
    pi = np.float32(np.pi)
    a = np.concatenate([a, np.float32([pi, -pi, 3 * pi - 1e-6, -3 * pi, 0.0])])
    w = np.asarray(jax.jit(xla_cpu.wrap)(a))
    assert np.all((w >= -pi) & (w < pi))
    k = (a.astype(np.float64) - w) / np.float64(two_pi)  # a - w is a whole number of float32 2 pi, exactly
    np.testing.assert_array_equal(k, np.round(k))
    np.testing.assert_allclose(w, np.mod(a + pi, two_pi) - pi, rtol=0, atol=5e-7)
    tree = (jnp.arange(6.0).reshape(2, 3), jnp.ones(4, jnp.int32))
    out = jax.jit(xla_cpu.materialize)(tree, jnp.zeros((), jnp.int32))
    for o, t in zip(out, tree):
        np.testing.assert_array_equal(o, t)


@pytest.mark.slow  # compiles two contact projections
def test_gated_contact_projection_equals_the_full_one_on_a_mixed_batch():
    """physics.step_batch projects only the worlds where a robot may reach a wall or another robot
    (the wall pushes alone where only a wall is in reach): the same states and contacts as projecting
    every world, when few or many worlds (more than a chunk) need it, with shared and with per-world
    params, and with chunks sized to what is pending."""
    from fishjax.formation import physics

    p = E.make_params("full")
    n_worlds = 48
    k_reset, k_pos, k_act = jax.random.split(jax.random.key(5), 3)
    _, s = jax.jit(jax.vmap(E.reset, in_axes=(0, None)))(jax.random.split(k_reset, n_worlds), p)
    spread = jnp.linspace(0.05, 0.5, n_worlds)[:, None, None]  # crowded .. far apart (some at the walls)
    pos = jnp.asarray(p.centre_m) + spread * jax.random.normal(k_pos, (n_worlds, 3, 2))
    s = s.replace(world=s.world.replace(pos=pos, speed=jnp.full((n_worlds, 3), 0.25)))
    a = jax.random.uniform(
        k_act, (n_worlds, 3, 3), minval=jnp.array([0.0, 0.0, -0.8]), maxval=jnp.array([3.0, 0.8, 0.8])
    )
    z = jax.random.normal(jax.random.key(6), (n_worlds, 11))
    pw = jax.tree.map(lambda x: jnp.broadcast_to(jnp.asarray(x), (n_worlds,) + jnp.shape(x)), p.world)

    @jax.jit
    def run(z, ws, a):
        full = physics.step_batch(z, ws, a, p.world, contact_chunk=0)
        gated = [
            physics.step_batch(z, ws, a, p.world, contact_chunk=4),  # several chunks of 4
            physics.step_batch(z, ws, a, pw, params_axis=0, contact_chunk=4),
            physics.step_batch(z, ws, a, p.world),
        ]  # chunks sized to the worlds pending (where_sized)
        new, _ = jax.vmap(physics.world.integrate, in_axes=(0, 0, 0, None))(z, ws, a, p.world)
        pool = jnp.array([p.world.pool_w_m, p.world.pool_h_m])
        return full, gated, physics.may_touch(new.pos, ws.alive, pool)

    (ws_f, c_f), gated, near = run(z, s.world, a)
    assert 5 < int(near.sum()) < n_worlds - 5 and int(c_f.sum()) > 10  # both paths are exercised
    for ws_g, c_g in gated:
        for f in ("pos", "speed", "heading"):
            np.testing.assert_allclose(getattr(ws_g, f), getattr(ws_f, f), atol=1e-6, err_msg=f)  # fusion rounding
        np.testing.assert_array_equal(c_g, c_f)


@pytest.mark.slow  # compiles the batched baseline
def test_batched_baseline_with_gated_avoidance_equals_the_per_world_law():
    """baseline.act_batch computes the collision avoidance only where two robots are within its reach:
    the same actions as vmap(baseline.act) on worlds from crowded to far apart, shared and per-world params."""
    from fishjax.formation import baseline as B

    p = E.make_params("full")
    n_worlds = 96
    k_reset, k_pos, k_h, k_v = jax.random.split(jax.random.key(8), 4)
    _, s = jax.jit(jax.vmap(E.reset, in_axes=(0, None)))(jax.random.split(k_reset, n_worlds), p)
    spread = jnp.linspace(0.05, 0.8, n_worlds)[:, None, None]
    pos = jnp.asarray(p.centre_m) + spread * jax.random.normal(k_pos, (n_worlds, 3, 2))
    pose = jnp.concatenate([pos, jax.random.uniform(k_h, (n_worlds, 3, 1), minval=-3.0, maxval=3.0)], -1)
    vel = 0.2 * jax.random.normal(k_v, (n_worlds, 1, 3, 3)) * jnp.array([1.0, 1.0, 0.0])
    hist = pose[:, None] - jnp.arange(s.obs_hist.shape[1])[None, :, None, None] * p.world.dt_s * vel
    s = s.replace(obs_pose=pose, obs_hist=hist, drift_est=0.02 * jnp.ones_like(s.drift_est))
    pw = jax.tree.map(lambda x: jnp.broadcast_to(jnp.asarray(x), (n_worlds,) + jnp.shape(x)), p)

    @jax.jit
    def run(s):
        ref = jax.vmap(B.act, in_axes=(0, None))(s, p)
        near = jax.vmap(B.avoidance_may_act, in_axes=(0, 0, None))(s.obs_pose, s.obs_hist, p.world.dt_s)
        return ref, [B.act_batch(s, p), B.act_batch(s, pw, params_axis=0)], near

    ref, got, near = run(s)
    assert 10 < int(near.sum()) < n_worlds - 10  # both paths are exercised
    for g in got:
        np.testing.assert_allclose(g, ref, atol=1e-5)  # fusion rounding, through the steering gains


def test_reset_keeps_robots_apart_and_leaves_apart_starts_as_the_simulator_draws_them():
    from fishjax.sim import world

    p = E.make_params("none")
    keys = jax.random.split(jax.random.key(11), 512)

    @jax.jit
    def run(keys):
        key_w = jax.vmap(lambda k: jax.random.split(k, 5)[0])(keys)
        raw = jax.vmap(lambda k: world.reset(k, p.world, n_robots=3))(key_w)
        _, s = jax.vmap(E.reset, in_axes=(0, None))(keys, p)
        tries = jax.vmap(lambda k: E.separated_start(k, p)[1])(key_w)
        clear = jax.vmap(geometry.clearance, in_axes=(0, None))
        return clear(raw, p), clear(s.world, p), tries, raw.pos, s.world.pos

    c_raw, c_new, tries, pos_raw, pos_new = run(keys)
    assert int((c_raw < p.min_clearance_m).sum()) > 5  # the simulator's draws do come close
    assert float(c_new.min()) >= p.min_clearance_m
    first = np.asarray(tries) == 1
    np.testing.assert_array_equal(first, np.asarray(c_raw) >= p.min_clearance_m)
    np.testing.assert_array_equal(np.asarray(pos_new)[first], np.asarray(pos_raw)[first])


@pytest.mark.slow  # compiles the environment in subprocesses
def test_bench_splits_the_worlds_between_cpu_devices():
    """`formation bench` exposes one CPU device per core (and keeps YNNPACK out of the reductions) and
    runs each device's share of the worlds; with --devices 1, one program (the same numbers' route)."""
    import json
    import os
    import subprocess
    import sys

    env = {k: v for k, v in os.environ.items() if k != "XLA_FLAGS"}
    for devices in (2, 1):
        out = subprocess.run(
            [
                sys.executable,
                "-m",
                "fishjax.cli",
                "formation",
                "bench",
                "--no-ppo",
                "--json",
                "--worlds",
                "8",
                "--steps",
                "2",
                "--repeats",
                "1",
                "--warmup",
                "2",
                "--devices",
                str(devices),
            ],
            capture_output=True,
            text=True,
            env=env,
            timeout=300,
        )
        assert out.returncode == 0, out.stderr[-2000:]
        res = json.loads(out.stdout.strip().splitlines()[-1])
        assert res["env_devices"] == devices and res["env_actions"] == "baseline"
        assert "--xla_cpu_experimental_ynn_fusion_type=" in res["xla_flags"]
        assert res["env_steps_per_s"] > 0
