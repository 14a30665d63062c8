"""IOL with a window of T = 30 frames (the paper's main setting), fine-tuned from the T = 10 run.

    python -m fishjax.iol.train --config experiments/iol/iol_t30.py --workdir experiments/iol/runs/iol_t30
    (wired: fishjax train iol --config experiments/iol/iol_t30.py --workdir experiments/iol/runs/iol_t30)

Needs experiments/iol/runs/iol_t10/weights.msgpack (run iol_t10.py first): a T = 30 step costs
three T = 10 steps on this CPU (~2.3 s idle, 5-6 s with other jobs), so the model learns the
dynamics on short windows first and then trains 600 steps on 30-frame windows with a fresh
optimiser (override init_from="" for a run from scratch).  Same data and recipe as iol_t10.
Time here: ~1 h with other jobs running.  Expected: at least as good as iol_t10 (~0.35 / 0.3 /
0.5 px on simulated tracks); measured numbers in experiments/iol/README.md.
"""

from pathlib import Path

from fishjax.iol.train import IOLConfig


def get_config() -> IOLConfig:
    return IOLConfig(
        name="iol_t30",
        model="iol",
        window=30,
        steps=600,
        plateau_accumulation=25,
        init_from=str(Path(__file__).resolve().parent / "runs" / "iol_t10"),
    )
