"""Orbax checkpoints of a training state pytree; a rerun in the same workdir resumes by itself."""

from __future__ import annotations

from pathlib import Path

import jax


class Checkpointer:
    """Keep the last `max_to_keep` states of a run under workdir/checkpoints.

    save(step, state) is cheap to call every step: it writes only every `every` steps (and when
    forced).  restore_or(init_state) returns (state, step) from the newest checkpoint, restored
    into the structure, shapes, dtypes and shardings of `init_state` (an abstract target built with
    jax.eval_shape is enough), or (init_state, 0) when there is none.
    """

    def __init__(self, workdir, every: int, max_to_keep: int = 2):
        import orbax.checkpoint as ocp

        self._ocp = ocp
        self.directory = Path(workdir).absolute() / "checkpoints"
        self.every = every
        self.manager = ocp.CheckpointManager(
            self.directory,
            options=ocp.CheckpointManagerOptions(
                max_to_keep=max_to_keep, create=True, enable_async_checkpointing=False
            ),
        )

    def latest_step(self) -> int | None:
        return self.manager.latest_step()

    def save(self, step: int, state, force: bool = False) -> bool:
        if not force and (step % self.every != 0 or step == 0):
            return False
        if self.manager.latest_step() == step:
            return False
        self.manager.save(step, args=self._ocp.args.StandardSave(state))
        self.manager.wait_until_finished()
        return True

    def restore_or(self, init_state):
        step = self.manager.latest_step()
        if step is None:
            return init_state, 0
        abstract = jax.tree.map(_abstract, init_state)
        state = self.manager.restore(step, args=self._ocp.args.StandardRestore(abstract))
        return state, int(step)

    def close(self):
        self.manager.close()


def _abstract(x):
    if isinstance(x, jax.ShapeDtypeStruct):
        return x
    sharding = getattr(x, "sharding", None)
    return jax.ShapeDtypeStruct(x.shape, x.dtype, sharding=sharding)
