"""The circle-formation task's data: constants, `FormationParams` (task, noise, reward) and `FormationState`.

Shapes: R robots (`FormationParams.n_robots`), one world; a batch of worlds adds a leading axis.
"""

from __future__ import annotations

import jax
import numpy as np
from flax import struct

from fishjax.sim import world

FORMATIONS = ("equilateral", "isosceles_right", "right_30_60")
GAPS_DEG = np.array([[120.0, 120.0, 120.0], [180.0, 90.0, 90.0], [180.0, 120.0, 60.0]])
N_PHASES = 3
OBS_DIM = 20  # the last two: the analytic baseline's action (a residual policy adds to it)
ACT_DIM = 2
HIST = 4  # ring buffers: actuation delay and observation latency up to 3 steps
VHIST = 10  # observed poses kept for the velocity-over-ground estimate (0.36 s chord)


def gap_candidates(n):
    """Gap sequences a formation may take, (F, 2n, n) radians: n cyclic shifts of the sequence and n of its mirror."""
    out = []
    for g in np.deg2rad(GAPS_DEG):
        seqs = [np.roll(g, s) for s in range(n)] + [np.roll(g[::-1], s) for s in range(n)]
        out.append(seqs)
    return np.asarray(out, np.float32)


@struct.dataclass
class FormationParams:
    """Task, noise and reward settings of one world (every float field may be batched for a vmap)."""

    world: world.EnvParams = world.EnvParams()
    n_robots: int = struct.field(pytree_node=False, default=3)
    centre_m: tuple = (1.5, 1.0)
    radius_m: float = 0.6
    # Phase lengths (s): the first phase starts from a random placement, the others from a switch.
    # Training draws lengths in [lo, hi] and random formations; evaluation (`eval_schedule`) uses the
    # fixed order equilateral -> isosceles right -> 30-60-90 and the `*_hi` lengths.
    first_phase_s: tuple = (20.0, 40.0)
    next_phase_s: tuple = (12.0, 25.0)
    eval_schedule: bool = struct.field(pytree_node=False, default=False)
    # Actuation noise: delay drawn per episode in [delay_min, delay_max] steps; amplitude gain per robot.
    delay_min: int = 0
    delay_max: int = 0
    speed_spread: float = 0.0  # gain uniform in [1 - s, 1 + s]
    # Observation noise (what a vision tracker gives).
    pos_noise_m: float = 0.0
    heading_noise_rad: float = 0.0
    latency_min: int = 0
    latency_max: int = 0
    drop_prob: float = 0.0
    # Reward weights.
    w_radius: float = 1.0
    w_gap: float = 1.0
    w_heading: float = 0.5
    w_smooth: float = 0.05
    w_collision: float = 2.0
    w_wall: float = 1.0
    w_lost: float = 20.0
    lost_m: float = 1.0  # terminated when a robot is this far off the circle
    wall_margin_m: float = 0.25
    assign_margin: float = 0.05  # rad^2: hysteresis of the gap assignment
    # Reset: the simulator's random poses may touch; a start is redrawn (up to reset_tries times) until
    # every two robots' collision discs are at least this far apart (surface to surface).
    min_clearance_m: float = 0.1
    reset_tries: int = struct.field(pytree_node=False, default=16)


@struct.dataclass
class FormationState:
    """State of one world: the simulator's, the phase schedule, and what the controller has observed."""

    world: world.EnvState
    t: jax.Array  # () int, steps since reset
    formation: jax.Array  # (N_PHASES,) int, formation of each phase
    phase_start: jax.Array  # (N_PHASES + 1,) int, first step of each phase; last = episode length
    assign: jax.Array  # () int, chosen gap sequence (index into gap_candidates(R)[formation])
    act_hist: jax.Array  # (HIST, R, 2) last commanded actions, newest first
    delay: jax.Array  # () int, actuation delay in steps
    gain: jax.Array  # (R,) tail-beat amplitude gain (speed spread)
    pose_hist: jax.Array  # (HIST, R, 3) true (x, y, heading), newest first
    latency: jax.Array  # () int, observation latency in steps
    obs_pose: jax.Array  # (R, 3) last observed (x, y, heading)
    obs_hist: jax.Array  # (VHIST, R, 3) observed poses, newest first
    vel_est: jax.Array  # (R, 2) m/s velocity over ground from observed positions, in the robot's frame (fwd, left)
    model_speed: jax.Array  # (R,) m/s the robot's own model of its speed through water, from its commands
    drift_est: jax.Array  # (R, 2) m/s pool frame: velocity over ground minus the modelled swimming velocity
    contact: jax.Array  # (R,) bool, touching another robot after the last step


def make_params(noise: str = "none", eval_schedule: bool = False, n_robots: int = 3, **kw) -> FormationParams:
    """Params for noise "none" (a deterministic world) or "full" (the real platform's disturbances)."""
    # Two contact iterations (the simulator's default is 6, for piles of robots): three robots on a
    # circle touch in pairs at most, and the step costs 1.6-2x less.
    if noise == "none":
        w = world.EnvParams(current_sigma_mps=0.0, noise_speed_mps=0.0, noise_turn_radps=0.0, collide_iters=2)
        p = FormationParams(world=w)
    elif noise == "full":
        w = world.EnvParams(current_sigma_mps=0.02, noise_speed_mps=0.02, noise_turn_radps=0.08, collide_iters=2)
        p = FormationParams(
            world=w,
            delay_min=1,
            delay_max=3,
            speed_spread=0.1,
            pos_noise_m=0.008,
            heading_noise_rad=0.05,
            latency_min=1,
            latency_max=2,
            drop_prob=0.05,
        )
    else:
        raise ValueError(f"noise {noise!r}: expected 'none' or 'full'")
    return p.replace(eval_schedule=eval_schedule, n_robots=n_robots, **kw)
