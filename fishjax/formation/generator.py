"""Start states of the formation task: where the robots start, the phase schedule, the episode's noise draws."""

from __future__ import annotations

import jax
import jax.numpy as jnp

from fishjax.formation.geometry import best_assignment, circle_geometry, clearance
from fishjax.formation.types import ACT_DIM, FORMATIONS, HIST, N_PHASES, VHIST, FormationParams, FormationState
from fishjax.sim import world


def schedule(key, params: FormationParams):
    """The episode's phases: formation (N_PHASES,) int and first step of each phase (N_PHASES + 1,) int
    (the last: the episode's length); fixed in evaluation (`eval_schedule`), drawn in training."""
    dt = params.world.dt_s
    key_len, key_f0, key_f = jax.random.split(key, 3)
    if params.eval_schedule:
        lengths = jnp.array([params.first_phase_s[1]] + [params.next_phase_s[1]] * (N_PHASES - 1))
        formation = jnp.arange(N_PHASES) % len(FORMATIONS)
    else:
        u = jax.random.uniform(key_len, (N_PHASES,))
        lo = jnp.array([params.first_phase_s[0]] + [params.next_phase_s[0]] * (N_PHASES - 1))
        hi = jnp.array([params.first_phase_s[1]] + [params.next_phase_s[1]] * (N_PHASES - 1))
        lengths = lo + u * (hi - lo)
        # Every switch changes the formation (a phase never repeats the one before it).
        f0 = jax.random.randint(key_f0, (), 0, len(FORMATIONS))
        steps = jax.random.randint(key_f, (N_PHASES - 1,), 1, len(FORMATIONS))
        formation = jnp.mod(f0 + jnp.concatenate([jnp.zeros(1, int), jnp.cumsum(steps)]), len(FORMATIONS))
    starts = jnp.concatenate([jnp.zeros(1, int), jnp.cumsum(jnp.round(lengths / dt).astype(int))])
    return formation.astype(jnp.int32), starts.astype(jnp.int32)


def separated_start(key, params: FormationParams):
    """`world.reset(key)`, redrawn from fold_in(key, i) (i = 1 .. reset_tries - 1) while two robots are
    closer than `min_clearance_m` (`clearance`).  A start that is apart on the first draw is the
    simulator's own, unchanged.  Returns (world state, tries () int used)."""
    n = params.n_robots

    def draw(i):
        return world.reset(jax.random.fold_in(key, i), params.world, n_robots=n)

    def cond(c):
        i, ws = c
        return (clearance(ws, params) < params.min_clearance_m) & (i < params.reset_tries - 1)

    i, ws = jax.lax.while_loop(
        cond,
        lambda c: (c[0] + 1, draw(c[0] + 1)),
        (jnp.zeros((), jnp.int32), world.reset(key, params.world, n_robots=n)),
    )
    return ws, i + 1


def initial_state(key, params: FormationParams) -> FormationState:
    """A random start, robots at least `min_clearance_m` apart, its phase schedule and noise draws."""
    n = params.n_robots
    key_w, key_s, key_d, key_g, key_l = jax.random.split(key, 5)
    ws = separated_start(key_w, params)[0]
    formation, starts = schedule(key_s, params)
    pose = jnp.concatenate([ws.pos, ws.heading[:, None]], -1)
    state = FormationState(
        world=ws,
        t=jnp.zeros((), jnp.int32),
        formation=formation,
        phase_start=starts,
        assign=jnp.zeros((), jnp.int32),
        act_hist=jnp.zeros((HIST, n, ACT_DIM)),
        delay=jax.random.randint(key_d, (), params.delay_min, params.delay_max + 1),
        gain=1.0 + params.speed_spread * jax.random.uniform(key_g, (n,), minval=-1.0, maxval=1.0),
        pose_hist=jnp.tile(pose[None], (HIST, 1, 1)),
        latency=jax.random.randint(key_l, (), params.latency_min, params.latency_max + 1),
        obs_pose=pose,
        obs_hist=jnp.tile(pose[None], (VHIST, 1, 1)),
        vel_est=jnp.zeros((n, 2)),
        model_speed=jnp.zeros(n),
        drift_est=jnp.zeros((n, 2)),
        contact=jnp.zeros(n, bool),
    )
    geo = circle_geometry(pose, params)
    state = state.replace(assign=best_assignment(geo, formation[0], state.assign, params.replace(assign_margin=0.0)))
    return state
