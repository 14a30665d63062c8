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


def env_bench(n_worlds: int = 4096, n_steps: int = 100, repeats: int = 3, impl: str = "batch") -> dict:
    """World steps per second of `n_worlds` worlds of 3 robots stepped by a `lax.scan` of n_steps (full
    noise, auto-reset, zero actions).  impl "batch": `env.step_batch`; "vmap": `vmap(env.step_auto)` (the
    first implementation).  Episodes start at random times in their schedule, so worlds finish and reset
    at the steady-state rate (~1 in 1700 per step), as in training, not all at once or never."""
    import jax
    import jax.numpy as jnp

    from fishjax.formation import env as E

    params = E.make_params("full")
    if impl == "batch":
        step = lambda k, s, a: E.step_batch(k, s, a, params)  # noqa: E731
    elif impl == "vmap":
        step = lambda k, s, a: jax.vmap(E.step_auto, in_axes=(0, 0, 0, None))(jax.random.split(k, n_worlds), s, a, params)  # noqa: E731
    else:
        raise ValueError(f"impl {impl!r}: expected batch or vmap")

    @jax.jit
    def run_env(key):
        key_start, key_run = jax.random.split(key)
        s = steady_start(key_start, n_worlds, params)
        a = jnp.zeros((n_worlds, params.n_robots, 2))

        def body(s, k):
            out = step(k, s, a)
            return out[1], out[2].sum() + out[4].sum()

        _, stats = jax.lax.scan(body, s, jax.random.split(key_run, n_steps))
        return stats

    compile_s, sec = _timed(run_env, jax.random.key, repeats)
    return dict(env_steps_per_s=n_worlds * n_steps / sec, robot_steps_per_s=3 * n_worlds * n_steps / sec,
                env_compile_s=compile_s, env_worlds=n_worlds, env_impl=impl, device=str(jax.devices()[0].platform),
                cpu_count=__import__("os").cpu_count())


def bench(n_worlds: int = 4096, n_steps: int = 100, repeats: int = 3, ppo_config=None, ppo_updates: int = 2,
          with_ppo: bool = True, impl: str = "batch") -> dict:
    """{"env_steps_per_s", "robot_steps_per_s", "ppo_steps_per_s", ...}: env = `env_bench`; ppo = world
    steps per second of whole PPO updates (rollout + GAE + epochs) of `ppo_config` (default PPOConfig())."""
    import jax

    from fishjax.formation import ppo

    env = env_bench(n_worlds, n_steps, repeats, impl)
    if not with_ppo:
        return env
    cfg = ppo_config or ppo.PPOConfig()
    init, run = ppo.make_runner(cfg)
    runner = jax.jit(init)(jax.random.key(0))
    run_j = jax.jit(lambda r: run(r, ppo_updates)[1]["reward"])
    ppo_compile, ppo_s = _timed(run_j, lambda i: runner, repeats)
    world_steps = cfg.num_envs * cfg.num_steps * ppo_updates
    return dict(env, ppo_steps_per_s=world_steps / ppo_s, ppo_robot_steps_per_s=3 * world_steps / ppo_s,
                ppo_compile_s=ppo_compile, ppo_num_envs=cfg.num_envs, ppo_num_steps=cfg.num_steps)
