"""Where `env.step_batch` spends its time: variants of the bench's scanned step with pieces stubbed out,
timed round-robin in one process (medians), so the ratios share the machine's load.

    nice -n 15 python experiments/formation/profile_step.py --worlds 16384 --steps 30 --reps 9

Each variant is a scan of `--steps` steps over W worlds of 3 robots from the bench's start (full noise,
random points of the schedule, zero actions), reducing something of every output so nothing is
dead-code eliminated ("obs" is consumed too, which `formation bench` does not do).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import time

import jax
import jax.numpy as jnp

from fishjax.formation import dynamics, physics
from fishjax.formation import env as E
from fishjax.formation.bench import steady_start


def make_variants(params, n_worlds):
    pw = params.world

    def full(k, s, a):
        obs, s2, r, term, trunc, info = E.step_batch(k, s, a, params)
        return s2, r.sum() + trunc.sum() + obs.sum()

    def full_ungated(k, s, a):  # the contact projection on every world (before collide_gated)
        obs, s2, r, term, trunc, info = E.step_batch(k, s, a, params, contact_chunk=0)
        return s2, r.sum() + trunc.sum() + obs.sum()

    def full_free_reset(k, s, a):  # finished worlds restart from world 0's state: what resets cost
        def restart_from_first(pending, fn, out, k):
            return jax.tree.map(lambda o: jnp.where(pending.reshape((-1,) + (1,) * (o.ndim - 1)), o[:1], o), out)

        real = E.where_chunked  # env's reference only: the contact projection keeps the real one
        E.where_chunked = restart_from_first
        try:
            obs, s2, r, term, trunc, info = E.step_batch(k, s, a, params)
        finally:
            E.where_chunked = real
        return s2, r.sum() + trunc.sum() + obs.sum()

    def full_no_obs(k, s, a):  # what `formation bench` sums
        obs, s2, r, term, trunc, info = E.step_batch(k, s, a, params)
        return s2, r.sum() + trunc.sum()

    def noise_only(k, s, a):
        n = E.batch_noise(k, n_worlds, 3)
        return s, n["z_world"].sum() + n["z_obs"].sum() + n["u_drop"].sum()

    def integrate_only(k, s, a):
        z = E.batch_noise(k, n_worlds, 3)["z_world"]
        a2, hist, sim = jax.vmap(dynamics.actuate, in_axes=(0, 0, None))(s, a, params)
        new, pos0, u, off_c, off_w = jax.vmap(physics.integrate, in_axes=(0, 0, 0, None))(z, s.world, sim, pw)
        return s.replace(world=new, act_hist=hist), off_c.sum() + off_w.sum()

    def physics_only(iters):
        def f(k, s, a):
            z = E.batch_noise(k, n_worlds, 3)["z_world"]
            a2, hist, sim = jax.vmap(dynamics.actuate, in_axes=(0, 0, None))(s, a, params)
            ws, contact = physics.step_batch(z, s.world, sim, pw.replace(collide_iters=iters))
            return s.replace(world=ws, act_hist=hist, contact=contact), contact.sum()

        return f

    def after_only(k, s, a):  # observation, measurement, reward, errors on the free-swimming step
        noise = E.batch_noise(k, n_worlds, 3)
        a2, hist, sim = jax.vmap(dynamics.actuate, in_axes=(0, 0, None))(s, a, params)
        new, u = jax.vmap(
            jax.tree_util.Partial(__import__("fishjax.sim.world", fromlist=["x"]).integrate), in_axes=(0, 0, 0, None)
        )(noise["z_world"], s.world, sim, pw)
        contact = jnp.zeros((n_worlds, 3), bool)
        obs, s2, r, term, trunc, info = jax.vmap(E._after_physics, in_axes=(0, 0, 0, 0, 0, 0, None))(
            noise, s, a2, hist, new, contact, params
        )
        return s2, r.sum() + obs.sum() + trunc.sum()

    def observe_only(k, s, a):
        obs = jax.vmap(E.observe, in_axes=(0, None))(s, params)
        return s.replace(t=s.t + 1), obs.sum()

    def baseline_only(k, s, a):
        from fishjax.formation import baseline

        act = jax.vmap(baseline.act, in_axes=(0, None))(s, params)
        return s.replace(t=s.t + 1), act.sum()

    def reward_errors_only(k, s, a):
        r = jax.vmap(E.reward, in_axes=(0, 0, 0, 0, None))(s, a, a, s.contact, params)
        er, eg = jax.vmap(E.errors, in_axes=(0, None))(s, params)
        return s.replace(t=s.t + 1), r.sum() + er.sum() + eg.sum()

    def measure_only(k, s, a):  # the tracker model + apply_measurement (estimates, assignment)
        noise = E.batch_noise(k, n_worlds, 3)

        def one(noise, s, a):
            pose = jnp.concatenate([s.world.pos, s.world.heading[:, None]], -1)
            pose_hist = jnp.concatenate([pose[None], s.pose_hist[:-1]], 0)
            z = noise["z_obs"]
            seen = pose_hist[s.latency] + jnp.concatenate(
                [params.pos_noise_m * z[:, :2], params.heading_noise_rad * z[:, 2:3]], -1
            )
            dropped = (noise["u_drop"] < params.drop_prob) & (params.drop_prob > 0)
            new = s.replace(t=s.t + 1, pose_hist=pose_hist)
            return E.apply_measurement(s, new, seen, dropped, a, params)

        s2 = jax.vmap(one)(noise, s, a)
        return s2, s2.vel_est.sum()

    last = lambda t: jax.tree.map(lambda x: jnp.moveaxis(x, 0, -1), t)  # noqa: E731

    def observe_wl(k, s, a):  # the state stored worlds-last, vmapped on the last axis
        obs = jax.vmap(E.observe, in_axes=(-1, None), out_axes=-1)(s, params)
        return s.replace(t=s.t + 1), obs.sum()

    def after_wl(k, s, a):
        noise = last(E.batch_noise(k, n_worlds, 3))
        al = jnp.moveaxis(a, 0, -1)
        a2, hist, sim = jax.vmap(dynamics.actuate, in_axes=(-1, -1, None), out_axes=-1)(s, al, params)
        new, u = jax.vmap(
            __import__("fishjax.sim.world", fromlist=["x"]).integrate, in_axes=(-1, -1, -1, None), out_axes=-1
        )(noise["z_world"], s.world, sim, pw)
        contact = jnp.zeros((3, n_worlds), bool)
        obs, s2, r, term, trunc, info = jax.vmap(E._after_physics, in_axes=(-1, -1, -1, -1, -1, -1, None), out_axes=-1)(
            noise, s, a2, hist, new, contact, params
        )
        return s2, r.sum() + obs.sum() + trunc.sum()

    variants_wl = {"observe_wl": observe_wl, "after_wl": after_wl}
    for v in variants_wl.values():
        v.worlds_last = True

    return {
        **variants_wl,
        "full": full,
        "full_ungated": full_ungated,
        "full_free_reset": full_free_reset,
        "measure": measure_only,
        "full_no_obs": full_no_obs,
        "noise": noise_only,
        "integrate": integrate_only,
        "physics_iters2": physics_only(params.world.collide_iters),
        "physics_iters0": physics_only(0),
        "after_physics": after_only,
        "observe": observe_only,
        "baseline": baseline_only,
        "reward_errors": reward_errors_only,
    }


def load_old(rev):
    """env.py, baseline.py and physics.py of git revision `rev` as modules (old_env, old_baseline, old_physics)."""
    import subprocess
    import sys
    import types
    from pathlib import Path

    root = Path(__file__).resolve().parents[2]
    mods = {}
    for name in ("physics", "env", "baseline"):
        src = subprocess.run(
            ["git", "-C", str(root), "show", f"{rev}:fishjax/formation/{name}.py"],
            capture_output=True,
            text=True,
            check=True,
        ).stdout
        src = src.replace("from fishjax.formation import env as E", "import old_env as E")
        src = src.replace("from fishjax.formation import baseline", "import old_baseline as baseline")
        src = src.replace("from fishjax.formation import physics", "import old_physics as physics")
        m = types.ModuleType(f"old_{name}")
        sys.modules[f"old_{name}"] = m
        mods[name] = (m, src)
    for m, src in mods.values():
        exec(compile(src, m.__name__, "exec"), m.__dict__)
    return mods["env"][0]


def build(step, params, n_worlds, n_steps):
    @jax.jit
    def run(key):
        key_start, key_run = jax.random.split(key)
        s = steady_start(key_start, n_worlds, params)
        a = jnp.zeros((n_worlds, params.n_robots, 2))
        if getattr(step, "worlds_last", False):
            s = jax.tree.map(lambda x: jnp.moveaxis(x, 0, -1), s)

        def body(s, k):
            s2, stat = step(k, s, a)
            return s2, stat

        return jax.lax.scan(body, s, jax.random.split(key_run, n_steps))[1]

    return run


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--worlds", type=int, default=16384)
    ap.add_argument("--steps", type=int, default=100)
    ap.add_argument("--reps", type=int, default=5)
    ap.add_argument("--only", nargs="*", default=None)
    ap.add_argument("--old", default=None, help="git revision: add variant full_old, its env.step_batch")
    args = ap.parse_args()
    params = E.make_params("full")
    variants = make_variants(params, args.worlds)
    if args.old:
        old = load_old(args.old)
        p_old = old.make_params("full")

        def conv(s, cls):
            return cls(**{f.name: getattr(s, f.name) for f in dataclasses.fields(s)})

        def full_old(k, s, a):
            obs, s2, r, term, trunc, info = old.step_batch(k, conv(s, old.FormationState), a, p_old)
            return conv(s2, E.FormationState), r.sum() + trunc.sum() + obs.sum()

        variants["full_old"] = full_old
    names = args.only or list(variants)
    runs, compile_s = {}, {}
    for n in names:
        runs[n] = build(variants[n], params, args.worlds, args.steps)
        t0 = time.perf_counter()
        jax.block_until_ready(runs[n](jax.random.key(0)))
        compile_s[n] = time.perf_counter() - t0
    times = {n: [] for n in names}
    cpu = {n: [] for n in names}
    for rep in range(args.reps):
        for n in names:
            t0, c0 = time.perf_counter(), time.process_time()
            jax.block_until_ready(runs[n](jax.random.key(rep + 1)))
            times[n].append(time.perf_counter() - t0)
            cpu[n].append(time.process_time() - c0)
    out = {}
    for n in names:
        t = sorted(times[n])[len(times[n]) // 2]
        c = sorted(cpu[n])[len(cpu[n]) // 2]
        print(n, "wall", [round(x, 3) for x in sorted(times[n])], "cpu", [round(x, 3) for x in sorted(cpu[n])])
        out[n] = dict(
            cpu_us_per_world_step=1e6 * c / (args.worlds * args.steps),
            us_per_world_step=1e6 * t / (args.worlds * args.steps),
            world_steps_per_s=args.worlds * args.steps / t,
            compile_s=round(compile_s[n], 1),
        )
    ref = out[names[0]]["us_per_world_step"]
    for n in names:
        out[n]["ratio_to_first"] = out[n]["us_per_world_step"] / ref
        print(
            f"{n:16s} cpu {out[n]['cpu_us_per_world_step']:7.3f} us  wall {out[n]['us_per_world_step']:7.3f} us/world-step  {out[n]['world_steps_per_s']:10.3e}/s  "
            f"x{out[n]['ratio_to_first']:.2f}  (compile {out[n]['compile_s']} s)",
            flush=True,
        )
    print(json.dumps(dict(worlds=args.worlds, steps=args.steps, reps=args.reps, variants=out)))


if __name__ == "__main__":
    main()
