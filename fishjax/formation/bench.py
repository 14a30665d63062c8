"""Throughput of the formation environment and of PPO training, compile time apart, medians of repeats."""

from __future__ import annotations

import time


def _timed(fn, arg_fn, repeats):
    import jax

    t0 = time.perf_counter()
    jax.block_until_ready(fn(arg_fn(0)))
    compile_s = time.perf_counter() - t0
    times = []
    for i in range(repeats):
        a = arg_fn(i + 1)
        t0 = time.perf_counter()
        jax.block_until_ready(fn(a))
        times.append(time.perf_counter() - t0)
    times.sort()
    return compile_s, times[len(times) // 2]


def steady_start(key, n_worlds: int, params, env=None):
    """(W,)-batched states of `n_worlds` fresh worlds, each at a random time of its schedule, so that
    worlds finish and reset at the steady-state rate.  env: the environment module (default
    fishjax.formation.env; experiments pass an older revision's)."""
    import jax
    import jax.numpy as jnp

    if env is None:
        from fishjax.formation import env
    key_reset, key_t = jax.random.split(key)
    _, s = jax.vmap(env.reset, in_axes=(0, None))(jax.random.split(key_reset, n_worlds), params)
    return s.replace(t=(jax.random.uniform(key_t, (n_worlds,)) * s.phase_start[:, -1]).astype(jnp.int32))


def env_bench(
    n_worlds: int = 4096,
    n_steps: int = 100,
    repeats: int = 3,
    impl: str = "batch",
    actions: str = "baseline",
    warmup: int = 250,
) -> dict:
    """World steps per second of `n_worlds` worlds of 3 robots stepped by a `lax.scan` of n_steps (full
    noise, auto-reset).  impl "batch": `env.step_batch`; "vmap": `vmap(env.step_auto)` (the first
    implementation).  actions "baseline": every robot does what the analytic baseline says (the
    observation's last two entries, free to read: the observation holds it), so robots swim the circle
    as under a trained policy; "zero": a constant command (1.25 Hz, straight on), which drives every
    robot into the walls and keeps most worlds in contact, the worst case for the contact projection.
    Episodes start at random times in their schedule, so worlds finish and reset at the steady-state
    rate (~1 in 1700 per step), as in training, not all at once or never, and `warmup` steps (10 s,
    not timed) run before the timed ones, which go on from there, so robots are not all where a reset
    puts them.  With several devices (`fishjax.runtime.configure_cpu`), the worlds are split evenly
    between them (`jax.shard_map`), each device stepping its share as one program."""
    import os

    import jax
    import jax.numpy as jnp
    from jax.sharding import Mesh, PartitionSpec

    from fishjax.formation import env as E

    if actions not in ("baseline", "zero"):
        raise ValueError(f"actions {actions!r}: expected baseline or zero")
    params = E.make_params("full")
    devices = jax.devices()
    n_dev = len(devices) if n_worlds % len(devices) == 0 else 1
    w_local = n_worlds // n_dev
    if impl == "batch":

        def step(k, s, a):
            return E.step_batch(k, s, a, params)

    elif impl == "vmap":

        def step(k, s, a):
            return jax.vmap(E.step_auto, in_axes=(0, 0, 0, None))(jax.random.split(k, w_local), s, a, params)

    else:
        raise ValueError(f"impl {impl!r}: expected batch or vmap")

    def scan_steps(s, obs, key, n):
        def body(carry, k):
            s, obs = carry
            a = obs[..., -2:] if actions == "baseline" else jnp.zeros((w_local, params.n_robots, 2))
            out = step(k, s, a)
            return (out[1], out[0]), out[2].sum() + out[4].sum()

        (s, obs), stats = jax.lax.scan(body, (s, obs), jax.random.split(key, n))
        return s, obs, stats.sum()

    def start_local(keys):  # (1,) keys -> the worlds of one device after `warmup` steps
        key_start, key_run = jax.random.split(keys[0])
        s = steady_start(key_start, w_local, params)
        s, obs, _ = scan_steps(s, jax.vmap(E.observe, in_axes=(0, None))(s, params), key_run, warmup)
        return s, obs

    def run_local(s, obs, keys):
        s, obs, total = scan_steps(s, obs, keys[0], n_steps)
        return s, obs, total[None]

    if n_dev > 1:
        mesh = Mesh(devices[:n_dev], ("w",))
        spec = PartitionSpec("w")
        start = jax.jit(jax.shard_map(start_local, mesh=mesh, in_specs=spec, out_specs=spec, check_vma=False))
        run_env = jax.jit(jax.shard_map(run_local, mesh=mesh, in_specs=spec, out_specs=spec, check_vma=False))
    else:
        start, run_env = jax.jit(start_local), jax.jit(run_local)
    carry = list(start(jax.random.split(jax.random.key(0), n_dev)))

    def timed_run(keys):  # continues from where the last run ended: the steady state goes on
        carry[0], carry[1], total = run_env(carry[0], carry[1], keys)
        return total

    compile_s, sec = _timed(timed_run, lambda i: jax.random.split(jax.random.key(i + 1), n_dev), repeats)
    return dict(
        env_steps_per_s=n_worlds * n_steps / sec,
        robot_steps_per_s=3 * n_worlds * n_steps / sec,
        env_compile_s=compile_s,
        env_worlds=n_worlds,
        env_impl=impl,
        env_actions=actions,
        env_devices=n_dev,
        env_warmup=warmup,
        device=str(devices[0].platform),
        cpu_count=os.cpu_count(),
        xla_flags=os.environ.get("XLA_FLAGS", ""),
    )


def bench(
    n_worlds: int = 4096,
    n_steps: int = 100,
    repeats: int = 3,
    ppo_config=None,
    ppo_updates: int = 2,
    with_ppo: bool = True,
    impl: str = "batch",
    actions: str = "baseline",
    warmup: int = 250,
) -> dict:
    """{"env_steps_per_s", "robot_steps_per_s", "ppo_steps_per_s", ...}: env = `env_bench`; ppo = world
    steps per second of whole PPO updates (rollout + GAE + epochs) of `ppo_config` (default PPOConfig())."""
    import jax

    from fishjax.formation import ppo

    env = env_bench(n_worlds, n_steps, repeats, impl, actions, warmup)
    if not with_ppo:
        return env
    cfg = ppo_config or ppo.PPOConfig()
    init, run = ppo.make_runner(cfg)
    runner = jax.jit(init)(jax.random.key(0))
    run_j = jax.jit(lambda r: run(r, ppo_updates)[1]["reward"])
    ppo_compile, ppo_s = _timed(run_j, lambda i: runner, repeats)
    world_steps = cfg.num_envs * cfg.num_steps * ppo_updates
    return dict(
        env,
        ppo_steps_per_s=world_steps / ppo_s,
        ppo_robot_steps_per_s=3 * world_steps / ppo_s,
        ppo_compile_s=ppo_compile,
        ppo_num_envs=cfg.num_envs,
        ppo_num_steps=cfg.num_steps,
    )
