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


def bench(n_worlds: int = 1024, n_steps: int = 100, repeats: int = 3, ppo_config=None, ppo_updates: int = 2,
          with_ppo: bool = True) -> dict:
    """{"env_steps_per_s", "robot_steps_per_s", "ppo_steps_per_s", ...}: env = vmapped worlds of 3 robots
    stepped by `lax.scan` (full noise, auto-reset, zero actions); ppo = world steps per second of whole PPO
    updates (rollout + GAE + epochs) of `ppo_config` (default PPOConfig())."""
    import jax
    import jax.numpy as jnp

    from fishjax.formation import env as E
    from fishjax.formation import ppo

    params = E.make_params("full")

    @jax.jit
    def run_env(key):
        _, s = jax.vmap(E.reset, in_axes=(0, None))(jax.random.split(key, n_worlds), params)

        def body(s, k):
            out = jax.vmap(E.step_auto, in_axes=(0, 0, 0, None))(jax.random.split(k, n_worlds), s,
                                                                 jnp.zeros((n_worlds, params.n_robots, 2)), params)
            return out[1], out[2].sum()

        return jax.lax.scan(body, s, jax.random.split(key, n_steps))[1]

    env_compile, env_s = _timed(run_env, jax.random.key, repeats)
    env = dict(env_steps_per_s=n_worlds * n_steps / env_s, robot_steps_per_s=3 * n_worlds * n_steps / env_s,
               env_compile_s=env_compile, env_worlds=n_worlds, device=str(jax.devices()[0].platform),
               cpu_count=__import__("os").cpu_count())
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
