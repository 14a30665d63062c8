"""Rebuild the four bundled IOL weights (fishjax/weights/iol_t10, iol_t30, il_t30, ol_t30.msgpack) from
nothing, in a workdir you name.

    python experiments/iol/bundled.py --workdir W --dry-run   # the steps and their commands
    python experiments/iol/bundled.py --workdir W             # all four; rerun the same command to resume
    cp W/iol_t10.msgpack W/iol_t30.msgpack W/il_t30.msgpack W/ol_t30.msgpack fishjax/weights/

Each run simulates its own training tracks (512 worlds x 1000 frames, ~2-3 min, cached in its run
folder) and trains with the config beside this file (`fishjax train iol`): IOL T=10 from scratch
(iol_t10.py, 1500 steps), then IOL T=30 fine-tuned from it (iol_t30.py, 600 steps); the ablations IL
(il_t30.py) and OL (ol_t30.py), 800 steps each from scratch. Two chains run side by side, as the
bundled weights were made (`--jobs 1`: one run at a time): iol_t10 -> iol_t30 and il_t30 -> ol_t30.
A run is finished when its weights.msgpack records its last step; a killed run resumes from its
checkpoint (every 250 steps). Each run's output goes to W/runs/<name>.out. W/<name>.msgpack are the
weights; the recipe says whether their bytes equal the bundled files'. `--tiny`: the tiny models,
2 steps on 4 simulated worlds (a check of the recipe, 6 min here on a loaded machine).

Time here, two chains beside a TAB training run (experiments/iol/results/logs/*.jsonl): iol_t10 67 min
then iol_t30 35 min; il_t30 40 min then ol_t30 45 min: ~1 h 45 min of wall time in all.
Result (experiments/iol/README.md; results/eval_iol.json): next-frame error on three unseen 5-robot
videos, head / body / tail, IOL T=30 0.396 / 0.333 / 0.496 px, T=10 0.393 / 0.337 / 0.536, IL
0.425 / 0.343 / 0.599, OL 0.421 / 0.352 / 0.587, against the Kalman filter's 0.623 / 0.380 / 1.774.
The tracks are seen through a random camera per world (`fishjax.render.camera`), whose scale range
changed in commit 442c37d (0.97-1.03x -> 0.85-1.06x), after the bundled weights were trained.
`--code DIR` runs every step with another checkout's fishjax, e.g. of commit 5d2a7d7:
`mkdir ../fishjax-5d2a7d7 && git archive 5d2a7d7 fishjax | tar -x -C ../fishjax-5d2a7d7`.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parent))  # experiments/recipe.py
from recipe import FISHJAX, ROOT, Step, code_env, compare, copy, run  # noqa: E402

# name -> (the run it starts from, tiny model)
RUNS = {
    "iol_t10": (None, "tiny"),
    "iol_t30": ("iol_t10", "tiny"),
    "il_t30": (None, "tiny_il"),
    "ol_t30": (None, "tiny_ol"),
}
TINY = [
    "steps=2",
    "data_worlds=4",
    "data_frames=100",
    "val_worlds=2",
    "val_windows=16",
    "eval_every=1",
    "checkpoint_every=1",
    "log_every=1",
]


def _finished(steps: int):
    def check(path: Path) -> bool:  # weights.msgpack is also written at every evaluation
        from fishjax.iol.predictor import load_weights

        return int(load_weights(path)[1].get("step", -1)) >= steps

    return check


def steps_for(workdir: Path, tiny: bool = False) -> list[Step]:
    from fishjax.config import load_config

    steps = []
    for name, (after, tiny_model) in RUNS.items():
        cfg = load_config(HERE / f"{name}.py")
        run_dir = workdir / "runs" / name
        sets = [f"init_from={workdir / 'runs' / after}"] if cfg.init_from else []
        sets += [*TINY, f"model={tiny_model}"] if tiny else []
        n = 2 if tiny else cfg.steps
        steps.append(
            Step(
                name,
                run_dir / "weights.msgpack",
                finished=_finished(n),
                after=[after] if after else [],
                cmd=[
                    *FISHJAX,
                    "train",
                    "iol",
                    "--config",
                    str(HERE / f"{name}.py"),
                    "--workdir",
                    str(run_dir),
                    *(["--set", *sets] if sets else []),
                ],
                log=workdir / "runs" / f"{name}.out",
                what=f"{cfg.model}, T={cfg.window}, {n} steps"
                + (f", from {after}" if cfg.init_from else ", from scratch"),
            )
        )
    for name in RUNS:
        steps.append(
            Step(
                f"export {name}",
                workdir / f"{name}.msgpack",
                after=[name],
                what=f"copy W/runs/{name}/weights.msgpack",
                fn=copy(workdir / "runs" / name / "weights.msgpack", workdir / f"{name}.msgpack"),
            )
        )
    return steps


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--workdir", required=True, type=Path, help="the runs and the weights go here")
    p.add_argument("--dry-run", action="store_true", help="print the steps and their commands, run nothing")
    p.add_argument("--jobs", type=int, default=2, help="runs at a time (default 2, as the bundled weights were made)")
    p.add_argument("--tiny", action="store_true", help="tiny models and runs: checks the recipe")
    p.add_argument(
        "--code",
        default=None,
        metavar="DIR",
        help="run the steps with the fishjax of this checkout "
        "(e.g. a git worktree of the commit the bundled files were made with)",
    )
    a = p.parse_args(argv)
    workdir = a.workdir.absolute()
    rc = run(steps_for(workdir, a.tiny), a.dry_run, jobs=a.jobs, env=code_env(a.code))
    if not a.dry_run:
        compare({workdir / f"{n}.msgpack": ROOT / "fishjax" / "weights" / f"{n}.msgpack" for n in RUNS})
    return rc


if __name__ == "__main__":
    raise SystemExit(main())
