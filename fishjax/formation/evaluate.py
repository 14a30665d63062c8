"""Formation evaluation by the DESIGN.md protocol: many random starts, settled errors, worst robot.

Every start runs the evaluation schedule (equilateral 40 s -> isosceles right 25 s -> 30-60-90 25 s; see
`env.make_params(eval_schedule=True)`).  Per phase and start:
- radius / gap RMSE per robot over the settled part of the phase (its last `settle_s` seconds), from the
  true poses; the worst robot's value is the start's value; rows give the mean over starts (and p90, max);
- converge_s: time from the phase start after which every robot stays within `band_m` of the circle and
  `band_deg` of its gap until the phase ends (the phase length when it never does);
- collisions: robot contact onsets (a robot starting to touch another) during the phase, summed over
  robots, mean per start: one touch between two robots counts 2.
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
import numpy as np

from fishjax.formation import baseline as B
from fishjax.formation import env as E


def _baseline_act(key, obs, state, params, ctrl):
    return B.act(state, params, ctrl)


@functools.cache
def _policy_act(network):
    # One function per network architecture, so jit reuses its compiled rollout.
    def act(key, obs, state, params, ctrl):
        return network.apply(ctrl, obs, method=network.mean_action)

    return act


@functools.cache
def _shielded(act):
    # ctrl = (the controller's own ctrl, SafetyParams).
    def shielded(key, obs, state, params, ctrl):
        from fishjax.formation.safety import filter_actions

        return filter_actions(state, params, act(key, obs, state, params, ctrl[0]), ctrl[1])

    return shielded


def controller_fn(name: str, policy_params=None, network=None, safety=None):
    """A controller `act(key, obs (R, D), state, params, ctrl) -> action (R, 2)` and its pytree `ctrl`.

    "baseline": the SPL law on the observed poses; "policy": the PPO network's mean action on the
    local observations (pass `policy_params` and `network` from `ppo.load_weights`).  safety: a
    `safety.SafetyParams` to pass every action through `safety.filter_actions`.
    """
    if name == "baseline":
        act, ctrl = _baseline_act, B.BaselineParams()
    elif name == "policy":
        act, ctrl = _policy_act(network), policy_params
    else:
        raise ValueError(f"controller {name!r}: expected 'policy' or 'baseline'")
    return (act, ctrl) if safety is None else (_shielded(act), (ctrl, safety))


@functools.partial(jax.jit, static_argnames=("act", "n_steps", "record_pose"))
def rollout(keys, params, ctrl, act, n_steps: int, record_pose: bool = False):
    """Run worlds from `reset(keys[w])` for n_steps: per-step errors (W, T, R) and contacts, phases.

    With record_pose, also (pos (W, T, R, 2), head angle (W, T, R), joints (W, T, R, 3)) for drawing.
    """

    def one(key):
        key_reset, key_run = jax.random.split(key)
        obs, state = E.reset(key_reset, params)

        def body(carry, k):
            obs, state = carry
            key_act, key_env = jax.random.split(k)
            a = act(key_act, obs, state, params, ctrl)
            obs, state, r, term, trunc, info = E.step(key_env, state, a, params)
            out = dict(
                radius_err_m=info["radius_err_m"],
                gap_err_rad=info["gap_err_rad"],
                contact=info["contact"],
                phase=info["phase"],
                reward=r,
            )
            if record_pose:
                from fishjax.sim import world

                p, h, q = world.pose(state.world, params.world)
                out.update(pos=p, head=h, joints=q, obs_pos=state.obs_pose[:, :2])
            return (obs, state), out

        _, out = jax.lax.scan(body, (obs, state), jax.random.split(key_run, n_steps))
        return out

    return jax.vmap(one)(keys)


def rollout_starts(keys, params, ctrl, act, chunk: int = 64) -> dict:
    """`rollout` of one whole evaluation episode from each of `keys` (N,), `chunk` worlds at a time (the
    last chunk padded to the compiled batch): numpy arrays with a leading axis N."""
    n_steps, n = episode_steps(params), keys.shape[0]
    outs = []
    for i in range(0, n, chunk):
        k = keys[i : i + chunk]
        if k.shape[0] < chunk:  # pad to the compiled batch
            k = jnp.concatenate([k, keys[: chunk - k.shape[0]]])
        o = rollout(k, params, ctrl, act, n_steps)
        outs.append({kk: np.asarray(v)[: min(chunk, n - i)] for kk, v in o.items()})
    return {k: np.concatenate([o[k] for o in outs]) for k in outs[0]}


def episode_steps(params) -> int:
    dt = params.world.dt_s
    return int(round(params.first_phase_s[1] / dt)) + (E.N_PHASES - 1) * int(round(params.next_phase_s[1] / dt))


def phase_metrics(out: dict, params, settle_s=10.0, band_m=0.05, band_deg=5.0) -> list[dict]:
    """Rows per phase from a rollout (numpy dicts with (W, T, R) arrays); settle_s must be >= one step."""
    dt = params.world.dt_s
    n_settle = int(round(settle_s / dt))
    if n_settle < 1:  # idx[-0:] would be the whole phase, approach included
        raise ValueError(f"settle_s must be at least one step ({dt} s), got {settle_s}")
    er = np.asarray(out["radius_err_m"])
    eg = np.rad2deg(np.asarray(out["gap_err_rad"]))
    contact = np.asarray(out["contact"]).astype(bool)
    phase = np.asarray(out["phase"])[0]  # the evaluation schedule is the same for every world
    onsets = contact & ~np.concatenate([np.zeros_like(contact[:, :1]), contact[:, :-1]], 1)
    rows = []
    for p in range(E.N_PHASES):
        idx = np.nonzero(phase == p)[0]
        settle = idx[-n_settle:]
        r_rmse = np.sqrt((er[:, settle] ** 2).mean(1)).max(1)  # (W,) worst robot
        g_rmse = np.sqrt((eg[:, settle] ** 2).mean(1)).max(1)
        ok = (np.abs(er[:, idx]).max(2) <= band_m) & (np.abs(eg[:, idx]).max(2) <= band_deg)  # (W, Tp)
        # Converged at the first step after the last violation.
        bad_any = ~ok
        last_bad = np.where(bad_any.any(1), len(idx) - 1 - np.argmax(bad_any[:, ::-1], 1), -1)
        conv_s = (last_bad + 1) * dt
        converged = last_bad < len(idx) - 1
        coll = onsets[:, idx].sum((1, 2))
        rows.append(
            dict(
                formation=E.FORMATIONS[p],
                radius_rmse_m=float(r_rmse.mean()),
                gap_rmse_deg=float(g_rmse.mean()),
                converge_s=float(np.median(conv_s)),
                collisions=float(coll.mean()),
                radius_rmse_m_p90=float(np.percentile(r_rmse, 90)),
                radius_rmse_m_max=float(r_rmse.max()),
                gap_rmse_deg_p90=float(np.percentile(g_rmse, 90)),
                gap_rmse_deg_max=float(g_rmse.max()),
                converge_s_p90=float(np.percentile(conv_s, 90)),
                converged_frac=float(converged.mean()),
                collision_free_frac=float((coll == 0).mean()),
                phase_s=len(idx) * dt,
            )
        )
    return rows


def evaluate(
    controllers: dict,
    noises=("none", "full"),
    n_starts: int = 64,
    seed: int = 0,
    chunk: int = 64,
    settle_s: float = 10.0,
) -> list[dict]:
    """Rows {controller, noise, formation, radius_rmse_m, gap_rmse_deg, converge_s, collisions, ...}.

    controllers: {name: (act, ctrl)} from `controller_fn`.  The same starts (keys) for every controller
    and noise.  Worlds run in chunks of `chunk` (one compile per controller).
    """
    rows = []
    keys = jax.random.split(jax.random.key(seed), n_starts)
    for name, (act, ctrl) in controllers.items():
        for noise in noises:
            params = E.make_params(noise, eval_schedule=True)
            out = rollout_starts(keys, params, ctrl, act, chunk)
            for r in phase_metrics(out, params, settle_s=settle_s):
                rows.append(dict(controller=name, noise=noise, n_starts=n_starts, **r))
    return rows


def format_rows(rows) -> str:
    lines = [
        f"{'controller':10s} {'noise':5s} {'formation':16s} {'radius_cm':>9s} {'gap_deg':>8s} "
        f"{'conv_s':>7s} {'coll':>6s} {'conv%':>6s}"
    ]
    for r in rows:
        lines.append(
            f"{r['controller']:10s} {r['noise']:5s} {r['formation']:16s} {100 * r['radius_rmse_m']:9.2f} "
            f"{r['gap_rmse_deg']:8.2f} {r['converge_s']:7.1f} {r['collisions']:6.2f} "
            f"{100 * r['converged_frac']:6.1f}"
        )
    return "\n".join(lines)
