"""Rebuild the bundled keypoint refiner (fishjax/weights/refiner.msgpack) from nothing, in a workdir you name.

    python experiments/tab/bundled_refiner.py --workdir W --dry-run   # the steps and their commands
    python experiments/tab/bundled_refiner.py --workdir W             # all of it; rerun to resume
    cp W/refiner.msgpack fishjax/weights/refiner.msgpack

The refiner (`fishjax.models.refiner`, `fishjax.tab.refine`) never sees TAB's outputs, only labels
moved at random, so it needs no TAB weights. Steps:
1. Datasets (`fishjax synth`, ~6 min): W/data/synth_tab (seed 100: 3000 stills + 200 test stills) and
   W/data/synth_tab103 ... synth_tab107 (3000 stills each), then `touching_set.py`: seed 100's stills
   plus the stills of 103-107 in which two robots touch, 9236 stills, 81 % touching
   (W/data/synth_tab_touch5). With the same W as experiments/tab/bundled.py the datasets made there are reused.
2. `train_refiner.py`: every visible labelled part cut 3 times (399 090 patches of 32x32 native px,
   centred on the label moved by a random error), 8000 steps of 256, Adam 2e-3, cosine decay; resumes
   from its checkpoint (every 250 steps) when rerun. W/refiner.msgpack is its weights; the recipe says
   whether its bytes equal the bundled file's.
`--tiny`: 24-still datasets and 2 training steps on 8 of them, a check of the recipe (~2 min here).

Time here: the training took 59.6 min (experiments/tab/results/logs/refiner.jsonl; its first half beside
test runs and evaluations), the datasets ~6 min.
Result with stage 15 of the TAB, chosen on the validation stills of seed 201
(results/eval_val201_framehead*.json: AP 0.884 -> 0.920): on the 300 unseen stills of seed 7, AP 0.891 ->
0.923, touching 0.807 -> 0.856, apart 0.961 -> 0.981 (results/eval_tab_seed7_newrefiner.json); on the
real samples AP 0.624 -> 0.680, AP50 0.880 -> 0.942 (experiments/real/results/diagnosis_bundled_newrefiner.json).
The stills come from the code that runs the recipe. `--code DIR` runs every step with another checkout's
fishjax (experiments/tab/bundled.py's docstring says how to make one of commit 5d2a7d7, whose stills the
refiner of that time was trained on).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))
from bundled import dataset_steps  # noqa: E402  (experiments/tab/bundled.py)
from recipe import PY, ROOT, Step, code_env, compare, copy, run  # noqa: E402

BUNDLED = ROOT / "fishjax" / "weights" / "refiner.msgpack"


def steps_for(workdir: Path, tiny: bool = False) -> list[Step]:
    steps = dataset_steps(workdir, ["synth_tab_touch5"], tiny)
    run_dir = workdir / "runs" / "refiner"
    small = ["--steps", "2", "--max-images", "8", "--batch", "16"] if tiny else []
    steps.append(
        Step(
            "refiner",
            run_dir / "refiner.msgpack",
            cmd=[
                *PY,
                str(HERE / "train_refiner.py"),
                "--data",
                str(workdir / "data" / "synth_tab_touch5"),
                "--workdir",
                str(run_dir),
                *small,
            ],
            what="8000 steps of 256 patches (train_refiner.py's defaults)" if not tiny else "2 steps",
        )
    )
    steps.append(
        Step(
            "export",
            workdir / "refiner.msgpack",
            what="copy W/runs/refiner/refiner.msgpack",
            fn=copy(run_dir / "refiner.msgpack", workdir / "refiner.msgpack"),
        )
    )
    return steps


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--workdir", required=True, type=Path, help="datasets, the run and the weights go here")
    p.add_argument("--dry-run", action="store_true", help="print the steps and their commands, run nothing")
    p.add_argument("--until", default=None, metavar="STEP", help="stop after this step (a name --dry-run prints)")
    p.add_argument("--tiny", action="store_true", help="tiny datasets and run: checks the recipe")
    p.add_argument(
        "--code",
        default=None,
        metavar="DIR",
        help="run the steps with the fishjax of this checkout "
        "(e.g. a git worktree of the commit the bundled files were made with)",
    )
    a = p.parse_args(argv)
    workdir = a.workdir.absolute()
    rc = run(steps_for(workdir, a.tiny), a.dry_run, a.until, env=code_env(a.code))
    if not a.dry_run and a.until is None:
        compare({workdir / "refiner.msgpack": BUNDLED})
    return rc


if __name__ == "__main__":
    raise SystemExit(main())
