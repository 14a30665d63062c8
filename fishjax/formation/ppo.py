"""PPO in pure JAX for the circle-formation task: one shared policy, every robot an agent.

`make_train(config) -> train(key)`: a whole run (reset, rollouts by `lax.scan` over vmapped worlds,
GAE, clipped-surrogate epochs over minibatches, `lax.scan` over updates), jitted end to end; vmap it
over keys for seeds.  `make_runner(config)` gives the same update as `(init(key), run(runner, n))`
so that `train_and_evaluate(config, workdir)` can log, draw the learning curve and checkpoint (orbax,
resumes by itself) between chunks of updates.

Each robot of each world is one sample: observations (W, R, OBS_DIM) are flattened to (W * R, ...).
A truncated episode (time limit) is bootstrapped on the value of its final observation; a terminated
one (a robot lost) is not.
"""

from __future__ import annotations

import dataclasses
import json
import time
from collections.abc import Sequence
from pathlib import Path

import flax.linen as nn
import jax
import jax.numpy as jnp
import numpy as np
import optax

from fishjax.formation import env as E


@dataclasses.dataclass(frozen=True)
class PPOConfig:
    """Everything a run depends on.  Override fields by name (`fishjax formation train --set k=v`)."""

    name: str = "ppo"
    noise: str = "mix"  # "none" | "full" | "mix" (every other world with full noise)
    num_envs: int = 64  # worlds; each holds 3 robots (agents)
    num_steps: int = 128  # rollout length per update
    num_updates: int = 400
    update_epochs: int = 4
    num_minibatches: int = 4
    lr: float = 3e-4
    anneal_lr: bool = True
    gamma: float = 0.99
    gae_lambda: float = 0.95
    clip_eps: float = 0.2
    # Clip the value update to +-clip_eps of the rollout's value (PPO2's value clipping); False: the
    # plain squared error.  Unclipped did worse on ppo_linear (formation README, "What was tried": 469b032).
    clip_value: bool = True
    ent_coef: float = 0.0
    vf_coef: float = 0.5
    max_grad_norm: float = 0.5
    reward_scale: float = 0.1
    w_collision: float | None = None  # the env's contact penalty per robot-step (None: env default, 2)
    hidden: tuple = (64, 64)
    # The policy mean's own hidden sizes; None: the same as the value's (`hidden`), () a linear policy.
    actor_hidden: tuple | None = None
    init_log_std: float = -0.7
    # > 0: a residual policy, the robot does baseline action + residual_scale * policy action (the
    # baseline's action is the observation's last two entries); 0: the policy acts alone.
    residual_scale: float = 0.0
    seed: int = 0
    chunk_updates: int = 20  # updates per jitted call in train_and_evaluate (log + checkpoint between)


class ActorCritic(nn.Module):
    """Separate tanh MLPs for the Gaussian policy mean and the value; a state-independent log std.

    `actor_hidden` None: the mean's MLP has the value's sizes (`hidden`); () makes the mean linear in
    the observation.
    """

    hidden: Sequence[int] = (64, 64)
    init_log_std: float = -0.7
    residual_scale: float = 0.0
    actor_hidden: Sequence[int] | None = None

    def setup(self):
        ortho = nn.initializers.orthogonal
        sizes = self.hidden if self.actor_hidden is None else self.actor_hidden
        self.actor = [nn.Dense(h, kernel_init=ortho(np.sqrt(2))) for h in sizes]
        # A residual policy starts as exactly the baseline (zero mean residual): "no worse" from update 0.
        zero = self.residual_scale > 0
        self.mu = nn.Dense(E.ACT_DIM, kernel_init=nn.initializers.zeros if zero else ortho(0.01))
        self.critic = [nn.Dense(h, kernel_init=ortho(np.sqrt(2))) for h in self.hidden]
        self.v = nn.Dense(1, kernel_init=ortho(1.0))
        self.log_std = self.param("log_std", nn.initializers.constant(self.init_log_std), (E.ACT_DIM,))

    def __call__(self, obs):
        """obs (..., OBS_DIM) -> (mean (..., 2), log_std (2,), value (...,))."""
        a = obs
        for layer in self.actor:
            a = jnp.tanh(layer(a))
        c = obs
        for layer in self.critic:
            c = jnp.tanh(layer(c))
        return self.mu(a), self.log_std, self.v(c)[..., 0]

    def to_env(self, obs, a):
        """Policy output (..., 2) -> the robot's action: alone, or added to the baseline's (obs[..., -2:])."""
        if self.residual_scale > 0:
            return jnp.clip(obs[..., -2:] + self.residual_scale * a, -1.0, 1.0)
        return a

    def mean_action(self, obs):
        """The deterministic action (..., 2) used for evaluation."""
        return jnp.clip(self.to_env(obs, self(obs)[0]), -1.0, 1.0)


def network(config: PPOConfig) -> ActorCritic:
    actor = None if config.actor_hidden is None else tuple(config.actor_hidden)
    return ActorCritic(
        hidden=tuple(config.hidden),
        init_log_std=config.init_log_std,
        residual_scale=config.residual_scale,
        actor_hidden=actor,
    )


def env_params(config: PPOConfig):
    """Per-world params (leading axis num_envs) for the chosen noise."""
    kw = {} if config.w_collision is None else {"w_collision": config.w_collision}
    none, full = E.make_params("none", **kw), E.make_params("full", **kw)
    if config.noise == "none":
        pick = np.zeros(config.num_envs, bool)
    elif config.noise == "full":
        pick = np.ones(config.num_envs, bool)
    elif config.noise == "mix":
        pick = np.arange(config.num_envs) % 2 == 1
    else:
        raise ValueError(f"noise {config.noise!r}: expected none, full or mix")
    return jax.tree.map(lambda a, b: jnp.where(jnp.asarray(pick), jnp.asarray(b), jnp.asarray(a)), none, full)


def _gaussian_logp(x, mean, log_std):
    return jnp.sum(-0.5 * ((x - mean) / jnp.exp(log_std)) ** 2 - log_std - 0.5 * jnp.log(2 * jnp.pi), -1)


def clip_actor_critic(grads, max_norm):
    """Clip the policy's and the value's gradients by their own global norms.

    One norm over both lets the value loss (returns of tens) shrink the policy's step to nothing.
    """

    def is_critic(path):
        return any(getattr(k, "key", "") == "v" or getattr(k, "key", "").startswith("critic") for k in path)

    flat = jax.tree_util.tree_flatten_with_path(grads)[0]
    norms = {c: jnp.sqrt(sum(jnp.sum(g**2) for p, g in flat if is_critic(p) == c) + 1e-12) for c in (True, False)}
    scale = {c: jnp.minimum(1.0, max_norm / n) for c, n in norms.items()}
    return jax.tree_util.tree_map_with_path(lambda p, g: g * scale[is_critic(p)], grads)


def make_runner(config: PPOConfig):
    """(init(key) -> runner, run(runner, n_updates) -> (runner, metrics per update)).

    runner = {"params", "opt_state", "env_state", "obs", "update", "key"}: a plain pytree.
    """
    net = network(config)
    params_w = env_params(config)
    n_envs, n_steps = config.num_envs, config.num_steps
    n_agents = n_envs * 3
    batch = n_steps * n_agents
    minibatch = batch // config.num_minibatches
    total_steps = config.num_updates * config.update_epochs * config.num_minibatches

    def lr_schedule(count):
        frac = 1.0 - jnp.minimum(count / total_steps, 1.0)
        return config.lr * (frac if config.anneal_lr else 1.0)

    tx = optax.adam(lr_schedule, eps=1e-5)
    v_reset = jax.vmap(E.reset)

    def init(key):
        key_net, key_env, key_run = jax.random.split(key, 3)
        params = net.init(key_net, jnp.zeros((1, E.OBS_DIM)))
        obs, env_state = v_reset(jax.random.split(key_env, n_envs), params_w)
        return dict(
            params=params,
            opt_state=tx.init(params),
            env_state=env_state,
            obs=obs,
            update=jnp.zeros((), jnp.int32),
            key=jax.random.key_data(key_run),
        )

    def rollout(params, env_state, obs, key):
        def body(carry, key_t):
            env_state, obs = carry
            key_a, key_e = jax.random.split(key_t)
            mean, log_std, value = net.apply(params, obs)
            action = mean + jnp.exp(log_std) * jax.random.normal(key_a, mean.shape)
            logp = _gaussian_logp(action, mean, log_std)
            obs2, env_state, reward, term, trunc, info = E.step_batch(
                key_e, env_state, net.apply(params, obs, action, method=net.to_env), params_w, params_axis=0
            )
            next_value = net.apply(params, info["final_obs"])[2]
            tr = dict(
                obs=obs,
                action=action,
                logp=logp,
                value=value,
                reward=reward * config.reward_scale,
                term=jnp.broadcast_to(term[:, None], reward.shape).astype(jnp.float32),
                done=jnp.broadcast_to((term | trunc)[:, None], reward.shape).astype(jnp.float32),
                next_value=next_value,
                radius_err=jnp.abs(info["radius_err_m"]),
                gap_err=jnp.abs(info["gap_err_rad"]),
                contact=info["contact"].astype(jnp.float32),
                raw_reward=reward,
            )
            return (env_state, obs2), tr

        (env_state, obs), traj = jax.lax.scan(body, (env_state, obs), jax.random.split(key, n_steps))
        return env_state, obs, traj

    def gae(traj):
        def body(adv_next, t):
            delta = t["reward"] + config.gamma * t["next_value"] * (1 - t["term"]) - t["value"]
            adv = delta + config.gamma * config.gae_lambda * (1 - t["done"]) * adv_next
            return adv, adv

        _, adv = jax.lax.scan(body, jnp.zeros_like(traj["value"][0]), traj, reverse=True)
        return adv, adv + traj["value"]

    def loss_fn(params, mb):
        mean, log_std, value = net.apply(params, mb["obs"])
        logp = _gaussian_logp(mb["action"], mean, log_std)
        ratio = jnp.exp(logp - mb["logp"])
        adv = (mb["adv"] - mb["adv"].mean()) / (mb["adv"].std() + 1e-8)
        pg = -jnp.mean(jnp.minimum(ratio * adv, jnp.clip(ratio, 1 - config.clip_eps, 1 + config.clip_eps) * adv))
        vf_err = (value - mb["ret"]) ** 2
        if config.clip_value:
            v_clip = mb["value"] + jnp.clip(value - mb["value"], -config.clip_eps, config.clip_eps)
            vf_err = jnp.maximum(vf_err, (v_clip - mb["ret"]) ** 2)
        vf = 0.5 * jnp.mean(vf_err)
        entropy = jnp.sum(log_std + 0.5 * jnp.log(2 * jnp.pi * jnp.e))
        total = pg + config.vf_coef * vf - config.ent_coef * entropy
        kl = 0.5 * jnp.mean((logp - mb["logp"]) ** 2)
        return total, dict(pg_loss=pg, vf_loss=vf, entropy=entropy, approx_kl=kl)

    def update(runner, _):
        key = jax.random.fold_in(jax.random.wrap_key_data(runner["key"]), runner["update"])
        key_roll, key_perm = jax.random.split(key)
        env_state, obs, traj = rollout(runner["params"], runner["env_state"], runner["obs"], key_roll)
        adv, ret = gae(traj)
        data = dict(obs=traj["obs"], action=traj["action"], logp=traj["logp"], value=traj["value"], adv=adv, ret=ret)
        data = jax.tree.map(lambda x: x.reshape((batch,) + x.shape[3:]), data)

        def epoch(carry, key_e):
            params, opt_state = carry
            perm = jax.random.permutation(key_e, batch)
            mbs = jax.tree.map(lambda x: x[perm].reshape((config.num_minibatches, minibatch) + x.shape[1:]), data)

            def mb_step(carry, mb):
                params, opt_state = carry
                (loss, aux), grads = jax.value_and_grad(loss_fn, has_aux=True)(params, mb)
                grads = clip_actor_critic(grads, config.max_grad_norm)
                upd, opt_state = tx.update(grads, opt_state, params)
                return (optax.apply_updates(params, upd), opt_state), dict(aux, loss=loss)

            (params, opt_state), aux = jax.lax.scan(mb_step, (params, opt_state), mbs)
            return (params, opt_state), aux

        (params, opt_state), aux = jax.lax.scan(
            epoch, (runner["params"], runner["opt_state"]), jax.random.split(key_perm, config.update_epochs)
        )
        metrics = {k: v.mean() for k, v in aux.items()}
        metrics.update(
            reward=traj["raw_reward"].mean(),
            radius_err_m=traj["radius_err"].mean(),
            gap_err_deg=jnp.rad2deg(traj["gap_err"].mean()),
            contact=traj["contact"].mean(),
            terminated=traj["term"].mean(),
            log_std=params["params"]["log_std"].mean(),
        )
        runner = dict(
            runner, params=params, opt_state=opt_state, env_state=env_state, obs=obs, update=runner["update"] + 1
        )
        return runner, metrics

    def run(runner, n_updates: int):
        return jax.lax.scan(update, runner, None, length=n_updates)

    return init, run


def make_train(config: PPOConfig):
    """`train(key) -> (runner, metrics)`: the whole run, jitted end to end (a scan over all updates)."""
    init, run = make_runner(config)

    @jax.jit
    def train(key):
        return run(init(key), config.num_updates)

    return train


# ------------------------------------------------------------------------------------------------
# A run in a workdir: log, curve, checkpoints, weights
# ------------------------------------------------------------------------------------------------
def save_weights(params, path, config: PPOConfig):
    from flax import serialization

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_bytes(serialization.to_bytes(params))
    meta = {"hidden": list(config.hidden), "init_log_std": config.init_log_std, "residual_scale": config.residual_scale}
    if config.actor_hidden is not None:
        meta["actor_hidden"] = list(config.actor_hidden)
    path.with_suffix(".json").write_text(json.dumps(meta))
    return path


def load_weights(path):
    """(network, params) from a weights .msgpack (and the .json beside it); a run folder works too."""
    from flax import serialization

    path = Path(path)
    if path.is_dir():
        path = path / "weights.msgpack"
    if not path.is_file():
        raise FileNotFoundError(f"no policy weights at {path}")
    meta = json.loads(path.with_suffix(".json").read_text()) if path.with_suffix(".json").exists() else {}
    config = PPOConfig(
        hidden=tuple(meta.get("hidden", (64, 64))),
        init_log_std=meta.get("init_log_std", -0.7),
        residual_scale=meta.get("residual_scale", 0.0),
        actor_hidden=None if meta.get("actor_hidden") is None else tuple(meta["actor_hidden"]),
    )
    net = network(config)
    target = net.init(jax.random.key(0), jnp.zeros((1, E.OBS_DIM)))
    return net, serialization.from_bytes(target, path.read_bytes())


def train_and_evaluate(config: PPOConfig, workdir, progress: bool = True) -> dict:
    """Train in `workdir` (resumes from its checkpoint); writes log.jsonl, curve.png, weights.msgpack.

    Runs exactly `num_updates` updates in all: chunks of `chunk_updates`, the last one the remainder.
    Returns the last update's metrics (from log.jsonl when the run had already finished) plus wall time,
    steps and `updates_run`, the updates this call ran (0 on a finished run).
    """
    from fishjax.training.checkpoint import Checkpointer
    from fishjax.training.metrics import RunLog
    from fishjax.training.metrics import progress as bar

    workdir = Path(workdir)
    workdir.mkdir(parents=True, exist_ok=True)
    (workdir / "config.json").write_text(json.dumps(dataclasses.asdict(config), indent=1))
    init, run = make_runner(config)
    chunk = max(1, min(config.chunk_updates, config.num_updates))
    # n static: one compile per chunk length (the full chunk and, when num_updates % chunk, the remainder).
    run_chunk = jax.jit(run, static_argnums=(1,), donate_argnums=(0,))
    runner = jax.jit(init)(jax.random.key(config.seed))
    ckpt = Checkpointer(workdir, every=1, max_to_keep=2)
    runner, start = ckpt.restore_or(runner)
    log = RunLog(workdir)
    steps_per_update = config.num_envs * config.num_steps
    pb = bar(config.num_updates, int(runner["update"]), f"ppo {config.name}", unit="update", disable=not progress)
    last, t_start, compile_s = _last_logged(log), time.perf_counter(), None
    while (done := int(runner["update"])) < config.num_updates:
        n = min(chunk, config.num_updates - done)
        t0 = time.perf_counter()
        runner, metrics = run_chunk(runner, n)
        metrics = jax.device_get(metrics)
        dt = time.perf_counter() - t0
        if compile_s is None:
            compile_s = dt
        u_end = int(runner["update"])
        for i in range(n):
            rec = {k: float(v[i]) for k, v in metrics.items()}
            log.write(kind="train", step=u_end - n + i + 1, env_steps=(u_end - n + i + 1) * steps_per_update, **rec)
        last = {k: float(v[-1]) for k, v in metrics.items()}
        ckpt.save(u_end, {k: v for k, v in runner.items()}, force=True)
        pb.update(n)
        pb.set_postfix(
            reward=f"{last['reward']:.3f}", rad_cm=f"{100 * last['radius_err_m']:.1f}", gap=f"{last['gap_err_deg']:.1f}"
        )
        plot_curve(log, workdir / "curve.png", config)
    pb.close()
    ckpt.close()
    save_weights(runner["params"], workdir / "weights.msgpack", config)
    plot_curve(log, workdir / "curve.png", config)
    return dict(
        last,
        updates=int(runner["update"]),
        env_steps=int(runner["update"]) * steps_per_update,
        updates_run=int(runner["update"]) - start,
        wall_s=time.perf_counter() - t_start,
        first_chunk_s=compile_s,
    )


def _last_logged(log) -> dict:
    """Metrics of the last train record in `log` ({} if none): what a rerun on a finished run reports."""
    recs = log.records("train")
    return {k: v for k, v in recs[-1].items() if k not in ("kind", "step", "env_steps", "time")} if recs else {}


def export_weights(config: PPOConfig, workdir, out) -> tuple[Path, int]:
    """Policy weights of the newest checkpoint in `workdir` (a run still going, or stopped) -> `out`."""
    from fishjax.training.checkpoint import Checkpointer

    init, _ = make_runner(config)
    abstract = jax.eval_shape(init, jax.random.key(config.seed))
    ckpt = Checkpointer(workdir, every=1)
    if ckpt.latest_step() is None:
        raise FileNotFoundError(f"no checkpoint in {workdir}")
    runner, step = ckpt.restore_or(abstract)
    ckpt.close()
    return save_weights(runner["params"], out, config), step


def plot_curve(log, out_png, config: PPOConfig):
    """Learning curve: reward, radius and gap error (rollout means) against environment steps."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    recs = log.records("train")
    if not recs:
        return None
    x = np.array([r["env_steps"] for r in recs]) / 1e6
    fig, axes = plt.subplots(1, 3, figsize=(12, 3.2))
    for ax, key, scale, label in [
        (axes[0], "reward", 1, "reward per robot-step"),
        (axes[1], "radius_err_m", 100, "|radius error| cm"),
        (axes[2], "gap_err_deg", 1, "|gap error| deg"),
    ]:
        ax.plot(x, np.array([r[key] for r in recs]) * scale, lw=1)
        ax.set(xlabel="world steps (M), 3 robots each", title=label)
        ax.grid(alpha=0.3)
    axes[1].set_yscale("log")
    axes[2].set_yscale("log")
    fig.suptitle(f"PPO {config.name}: rollout means (noise {config.noise}, training schedule)", fontsize=9)
    fig.tight_layout()
    fig.savefig(out_png, dpi=90)
    plt.close(fig)
    return out_png
