"""`fishjax formation train | eval | demo | bench | run`: circle-formation control (issue 5).

Wired into the main CLI (fishjax/cli.py calls `add_parser(sub)`): `fishjax formation ...`, or
`python -m fishjax.formation.cli formation ...`.
Each subcommand parses its arguments and calls one library function.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from fishjax.cli_args import positive_float

BUNDLED = Path(__file__).resolve().parent.parent / "weights" / "formation_policy.msgpack"


def _train(args) -> int:
    from fishjax.config import load_config
    from fishjax.formation.ppo import train_and_evaluate

    cfg = load_config(args.config, args.set)
    last = train_and_evaluate(cfg, args.workdir, progress=not args.quiet)
    if not args.json and last["updates_run"] == 0:  # nothing to train; the log's metrics may be absent
        print(
            f"already finished at update {last['updates']} (num_updates {cfg.num_updates}); "
            f"weights, log.jsonl and curve.png in {args.workdir}"
        )
        return 0
    print(
        json.dumps(last)
        if args.json
        else f"{last['updates']} updates, {last['env_steps'] / 1e6:.1f} M world steps in {last['wall_s'] / 60:.1f} min: "
        f"reward {last['reward']:.3f}, |radius error| {100 * last['radius_err_m']:.1f} cm, |gap error| "
        f"{last['gap_err_deg']:.1f} deg (rollout means); weights, log.jsonl and curve.png in {args.workdir}"
    )
    return 0


def _export(args) -> int:
    from fishjax.config import load_config
    from fishjax.formation.ppo import export_weights, plot_curve
    from fishjax.training.metrics import RunLog

    cfg = load_config(args.config, args.set)
    path, step = export_weights(cfg, args.workdir, args.out)
    plot_curve(RunLog(args.workdir), Path(args.workdir) / "curve.png", cfg)
    print(f"update {step} of {args.workdir} -> {path}")
    return 0


def controllers(names, weights, safety: bool = False) -> dict:
    """{name: (act, controller)} for "policy" (weights: a file or workdir, None: the bundled policy) and
    "baseline", each wrapped in the safety layer if asked (`evaluate.controller_fn`)."""
    from fishjax.formation import evaluate as V
    from fishjax.formation.safety import SafetyParams

    sp = SafetyParams() if safety else None
    out = {}
    for name in names:
        if name == "policy":
            from fishjax.formation.ppo import load_weights

            net, params = load_weights(weights or BUNDLED)
            out[name] = V.controller_fn("policy", params, net, safety=sp)
        else:
            out[name] = V.controller_fn(name, safety=sp)
    return out


def _eval(args) -> int:
    from fishjax.formation.evaluate import evaluate, format_rows

    if args.vision:
        return _eval_vision(args)

    rows = evaluate(
        controllers(args.controller, args.weights, args.safety),
        noises=args.noise,
        n_starts=args.starts,
        seed=args.seed,
        chunk=min(args.chunk, args.starts),
    )
    rows = [dict(r, safety=args.safety) for r in rows]
    if args.out:
        Path(args.out).parent.mkdir(parents=True, exist_ok=True)
        Path(args.out).write_text(json.dumps(rows, indent=1))
    print(json.dumps(rows) if args.json else format_rows(rows) + f"\n({args.starts} random starts per row)")
    return 0


def _eval_vision(args) -> int:
    from fishjax.formation import vision
    from fishjax.formation.evaluate import format_rows

    rows = []
    for name, (act, ctrl) in controllers(args.controller, args.weights, args.safety).items():
        for noise in args.noise:
            vis, ref = vision.run(
                act,
                ctrl,
                list(range(args.seed, args.seed + args.starts)),
                noise=noise,
                first_s=args.first_s,
                next_s=args.next_s,
                settle_s=args.settle_s,
                video=args.video if not rows else None,
                title=name,
                log=lambda s: print(s, file=sys.stderr, flush=True),
            )
            rows += [dict(r, safety=args.safety) for r in vis + ref]
    if args.out:
        Path(args.out).parent.mkdir(parents=True, exist_ok=True)
        Path(args.out).write_text(json.dumps(rows, indent=1))
    if args.json:
        print(json.dumps(rows))
    else:
        for obs in ("vision", "true_pose", "state_noise"):
            print(f"observation: {obs}")
            print(format_rows([r for r in rows if r["observation"] == obs]))
        v = rows[0]
        print(
            f"loop {v['loop_hz_median']:.1f} Hz median ({v['loop_ms_median']:.0f} ms: render {v['render_ms_median']:.0f}, "
            f"track {v['track_ms_median']:.0f}, control {v['control_ms_median']:.0f}); robots seen "
            f"{100 * v['robots_seen_frac']:.1f} % of frames; {args.starts} starts"
        )
    return 0


def _demo(args) -> int:
    from fishjax.formation.demo import write_demo

    ((act, ctrl),) = controllers([args.controller], args.weights, args.safety).values()
    res = write_demo(
        args.out, act, ctrl, noise=args.noise, seed=args.seed, frame_step=args.frame_step, title=args.controller
    )
    print(f"{res['frames']} frames ({res['seconds']:.0f} s) -> {res['video']}; errors over time -> {res['errors_png']}")
    return 0


def _bench(args) -> int:
    from fishjax.runtime import configure_cpu

    configure_cpu(devices=args.devices, ynn_fusion=args.ynn)
    from fishjax.formation.bench import bench

    res = [
        bench(
            n_worlds=w,
            n_steps=args.steps,
            repeats=args.repeats,
            with_ppo=not args.no_ppo and i == 0,
            impl=args.impl,
            actions=args.actions,
            warmup=args.warmup,
        )
        for i, w in enumerate(args.worlds)
    ]
    res = res[0] if len(res) == 1 else res
    print(
        json.dumps(res)
        if args.json
        else "\n".join(f"{k}: {v}" for r in (res if isinstance(res, list) else [res]) for k, v in r.items())
    )
    return 0


def add_parser(subparsers) -> argparse.ArgumentParser:
    """Add the `formation` command (train / eval / demo / bench) to an argparse subparsers object."""
    p = subparsers.add_parser(
        "formation",
        help="circle-formation control: train | eval | demo | bench",
        description="Three robots swim clockwise on a circle around a target and hold, in "
        "turn, an equilateral, an isosceles right and a 30-60-90 triangle.",
    )
    sub = p.add_subparsers(dest="formation_cmd", metavar="WHAT", required=True)

    q = sub.add_parser(
        "train",
        help="train the PPO policy from a config file",
        description="PPO in pure JAX; a rerun in the same workdir resumes from its checkpoint.",
    )
    q.add_argument("--config", required=True, help="experiment file, e.g. experiments/formation/ppo_linear.py")
    q.add_argument("--workdir", required=True, help="checkpoints, log.jsonl, curve.png and weights go here")
    q.add_argument(
        "--set", nargs="*", default=[], metavar="KEY=VALUE", help="override config fields, e.g. num_updates=10"
    )
    q.add_argument("--json", action="store_true", help="print the last update's metrics as one JSON object")
    q.add_argument("--quiet", action="store_true", help="no progress bar")
    q.set_defaults(func=_train)

    q = sub.add_parser(
        "export",
        help="policy weights from a run's newest checkpoint",
        description="Write the policy of the newest checkpoint of a (running or stopped) training run.",
    )
    q.add_argument("--config", required=True)
    q.add_argument("--workdir", required=True)
    q.add_argument("--out", required=True, help="weights .msgpack (a .json with the architecture is written beside it)")
    q.add_argument("--set", nargs="*", default=[], metavar="KEY=VALUE")
    q.set_defaults(func=_export)

    q = sub.add_parser(
        "eval",
        help="errors of the policy and the baseline over many random starts",
        description="Every start runs equilateral (40 s) -> isosceles right (25 s) -> 30-60-90 (25 s). "
        "Per phase: worst robot's radius and gap RMSE over the settled part (the last 10 s), "
        "mean over starts; time to converge (all robots within 5 cm and 5 deg until the "
        "phase ends), median over starts; collisions: robot contact onsets per "
        "start, summed over robots (a robot starting to touch another counts 1, so "
        "one touch between two robots counts 2).",
    )
    q.add_argument("--controller", nargs="+", default=["policy", "baseline"], choices=["policy", "baseline"])
    q.add_argument("--noise", nargs="+", default=["none", "full"], choices=["none", "full"])
    q.add_argument("--starts", type=int, default=64, help="random starts per row (default 64)")
    q.add_argument(
        "--seed",
        type=int,
        default=0,
        help="random seed the starts are drawn from (default 0; --vision: the starts are seeds SEED..SEED+STARTS-1)",
    )
    q.add_argument("--weights", default=None, help="policy weights .msgpack or a training workdir (default: bundled)")
    q.add_argument("--chunk", type=int, default=64, help="worlds simulated at once")
    q.add_argument("--out", default=None, help="also write the rows to this JSON file")
    q.add_argument("--json", action="store_true", help="print one JSON list of rows")
    q.add_argument(
        "--safety",
        action="store_true",
        help="pass every controller's actions through the predictive safety layer "
        "(fishjax.formation.safety: a command that would bring a robot within 0.15 m of another "
        "in the next 2 s is replaced)",
    )
    q.add_argument(
        "--vision",
        action="store_true",
        help="vision in the loop: render every step, track (bundled TAB + IOL), act on tracked poses; "
        "slow on a CPU: use few --starts; a shorter schedule (--first-s, --next-s)",
    )
    q.add_argument("--first-s", type=float, default=30.0, help="--vision: first phase length (s)")
    q.add_argument("--next-s", type=float, default=15.0, help="--vision: length of the phases after a switch (s)")
    # > 0: a settled part of 0 s would use the whole phase
    q.add_argument("--settle-s", type=positive_float, default=5.0, help="--vision: settled part of each phase (s)")
    q.add_argument("--video", default=None, help="--vision: mp4 of the first start (frames, tracked poses)")
    q.set_defaults(func=_eval)

    q = sub.add_parser(
        "demo",
        help="mp4 of the robots forming the three triangles, and an errors plot",
        description="One start of the evaluation schedule rendered with the simulator's renderer, "
        "circle and target drawn; writes OUT.mp4 and OUT_errors.png.",
    )
    q.add_argument("--out", required=True, help="mp4 path")
    q.add_argument("--controller", default="policy", choices=["policy", "baseline"])
    q.add_argument("--noise", default="none", choices=["none", "full"])
    q.add_argument("--seed", type=int, default=0, help="the start's random seed (default 0)")
    q.add_argument("--weights", default=None, help="policy weights (default: bundled)")
    q.add_argument("--frame-step", type=int, default=1, help="render every n-th control step (default 1: 25 fps)")
    q.add_argument("--safety", action="store_true", help="pass the actions through the safety layer (as eval --safety)")
    q.set_defaults(func=_demo)

    q = sub.add_parser(
        "bench",
        help="env_steps_per_s and ppo_steps_per_s",
        description="Vmapped worlds of 3 robots (full noise, auto-reset) and whole PPO updates; "
        "compile time apart, median of repeats.",
    )
    q.add_argument("--worlds", type=int, nargs="+", default=[4096], help="one or more world counts (a sweep)")
    q.add_argument(
        "--impl",
        default="batch",
        choices=["batch", "vmap"],
        help="batch: env.step_batch; vmap: vmap(env.step_auto), the first implementation",
    )
    q.add_argument("--steps", type=int, default=100)
    q.add_argument("--repeats", type=int, default=3)
    q.add_argument(
        "--actions",
        default="baseline",
        choices=["baseline", "zero"],
        help="baseline: robots swim the circle (the analytic baseline's actions); zero: a constant "
        "command that drives them into the walls (the contact projection's worst case)",
    )
    q.add_argument("--warmup", type=int, default=250, help="untimed steps first (default 250: 10 s of swimming)")
    q.add_argument(
        "--devices",
        type=int,
        default=None,
        help="CPU devices to split the worlds between (default: one per core; 1: one program)",
    )
    q.add_argument("--ynn", action="store_true", help="let XLA:CPU hand fused reductions to YNNPACK (slower here)")
    q.add_argument("--no-ppo", action="store_true", help="only the environment")
    q.add_argument("--json", action="store_true", help="print one JSON object")
    q.set_defaults(func=_bench)

    from fishjax.realtime.cli import add_formation_run_parser

    add_formation_run_parser(sub)  # `formation run`: the closed loop over sockets
    return p


def main(args) -> int:
    return args.func(args)


if __name__ == "__main__":
    parser = argparse.ArgumentParser(prog="fishjax")
    add_parser(parser.add_subparsers(dest="command", required=True))
    ns = parser.parse_args()
    from fishjax.runtime import enable_compilation_cache

    enable_compilation_cache()
    try:
        sys.exit(main(ns))
    except (ValueError, FileNotFoundError) as e:
        print(f"fishjax formation: error: {e}", file=sys.stderr)
        sys.exit(2)
