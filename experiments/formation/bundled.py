"""Rebuild the two bundled formation policies (fishjax/weights/formation_policy.msgpack and
formation_policy_linear.msgpack, each with its .json) from nothing, in a workdir you name.

    python experiments/formation/bundled.py --workdir W --dry-run   # the steps and their commands
    python experiments/formation/bundled.py --workdir W             # both; rerun the same command to resume
    cp W/formation_policy.* W/formation_policy_linear.* fishjax/weights/

1. formation_policy: `fishjax formation train --config experiments/formation/ppo_residual0.py`, PPO
   residual on the analytic baseline (robot action = baseline + 0.3 x policy, the residual head zero
   at init, so update 0 is the baseline), half the worlds with full noise, 60 updates of 64 worlds x
   128 steps (0.49 M world steps).
2. formation_policy_linear: `... --config experiments/formation/ppo_linear.py`, PPO from random weights
   with a linear policy mean, noise-free worlds, 1500 updates of 256 worlds x 64 steps (24.6 M world steps).
Each run checkpoints after every chunk of updates and resumes when rerun; a run is finished once it
has written its weights.msgpack. W/formation_policy*.msgpack are the weights; the recipe says whether
their bytes equal the bundled files'. `--tiny`: 2 updates of 8 worlds x 16 steps each (a check of
the recipe, 4 min here on a loaded machine).

Time here: ppo_residual0 0.9 min with nothing else running (1.3 min beside other jobs), ppo_linear 12.3
min with nothing else running (commit 5c01fce: a rerun wrote weights byte-identical to the bundled file).
Result (experiments/formation/README.md; results/eval.json, results/eval_ppo_linear_seed0.json; 64 random
starts): the residual policy, noise-free, radius RMSE <= 0.07 cm and gap RMSE <= 0.15 deg, every start
converged; under full noise 2.73-2.86 cm and 3.58-3.78 deg (the baseline 2.73-2.86 cm, 3.56-3.78 deg).
The linear policy, noise-free: radius <= 0.23 cm and gap <= 0.39 deg on every start, 64/64 converged,
no contact.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parent))  # experiments/recipe.py
from recipe import FISHJAX, ROOT, Step, code_env, compare, copy, run  # noqa: E402

# bundled name -> its config
POLICIES = {"formation_policy": "ppo_residual0", "formation_policy_linear": "ppo_linear"}
TINY = ["num_updates=2", "num_envs=8", "num_steps=16", "chunk_updates=1"]


def steps_for(workdir: Path, tiny: bool = False) -> list[Step]:
    steps = []
    for out, config in POLICIES.items():
        run_dir = workdir / "runs" / config
        steps.append(
            Step(
                config,
                run_dir / "weights.msgpack",
                cmd=[
                    *FISHJAX,
                    "formation",
                    "train",
                    "--config",
                    str(HERE / f"{config}.py"),
                    "--workdir",
                    str(run_dir),
                    *(["--set", *TINY] if tiny else []),
                ],
                what=f"-> {out}",
            )
        )
        for ext in (".json", ".msgpack"):  # the .msgpack last: its presence says the export is whole
            steps.append(
                Step(
                    f"export {out}{ext}",
                    workdir / f"{out}{ext}",
                    what=f"copy W/runs/{config}/weights{ext}",
                    fn=copy(run_dir / f"weights{ext}", workdir / f"{out}{ext}"),
                )
            )
    return steps


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--workdir", required=True, type=Path, help="the runs and the weights go here")
    p.add_argument("--dry-run", action="store_true", help="print the steps and their commands, run nothing")
    p.add_argument("--tiny", action="store_true", help="tiny runs: checks the recipe")
    p.add_argument(
        "--code",
        default=None,
        metavar="DIR",
        help="run the steps with the fishjax of this checkout "
        "(e.g. a git worktree of the commit the bundled files were made with)",
    )
    a = p.parse_args(argv)
    workdir = a.workdir.absolute()
    rc = run(steps_for(workdir, a.tiny), a.dry_run, env=code_env(a.code))
    if not a.dry_run:
        compare(
            {
                workdir / f"{n}{e}": ROOT / "fishjax" / "weights" / f"{n}{e}"
                for n in POLICIES
                for e in (".msgpack", ".json")
            }
        )
    return rc


if __name__ == "__main__":
    raise SystemExit(main())
