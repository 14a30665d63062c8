"""The formation task's action space: policy actions (R, 2) in [-1, 1] <-> the simulator's (R, 3) commands.

A policy action is (tail-beat frequency, turning offset), scaled to what the real robots accept at a
fixed amplitude; `from_command` inverts the simulator's steady-state maps for the analytic baseline.
"""

from __future__ import annotations

import jax.numpy as jnp

from fishjax.formation.types import FormationParams
from fishjax.sim import world

# Action scaling: a in [-1, 1]^2 -> tail-beat frequency and turning offset at a fixed amplitude.
FREQ_MID_HZ, FREQ_HALF_HZ = 1.25, 1.25
AMP_RAD = 0.5
OFFSET_MAX_RAD = 0.6


def to_action(a, gain, params: FormationParams):
    """Policy actions (R, 2) in [-1, 1] -> simulator actions (R, 3) (freq Hz, amp rad, offset rad)."""
    a = jnp.clip(a, -1.0, 1.0)
    freq = FREQ_MID_HZ + FREQ_HALF_HZ * a[:, 0]
    return jnp.stack([freq, AMP_RAD * gain, OFFSET_MAX_RAD * a[:, 1]], axis=-1)


def from_command(speed_mps, turn_radps, params: FormationParams):
    """Desired speed and turn rate per robot -> policy-space actions (R, 2) (inverse of `to_action`)."""
    act = world.command_to_action(speed_mps, turn_radps, params.world, amp_rad=AMP_RAD)
    return jnp.stack([(act[:, 0] - FREQ_MID_HZ) / FREQ_HALF_HZ, act[:, 2] / OFFSET_MAX_RAD], axis=-1)
