"""TAB stage 14: stage 13 trained on for the same schedule once more, in a data order of its own.

Why: stage 13 (stage 12 continued) still gained +0.006 / +0.011 touching AP (seed 7 / validation).

    fishjax train tab --config experiments/tab/cpu_skips4_more5.py --workdir experiments/tab/runs/cpu_skips4_more5
    python experiments/tab/evaluate.py --weights experiments/tab/runs/cpu_skips4_more5/tab_weights.msgpack --name cpu_skips4_more5

Needs stage 13 (experiments/tab/cpu_skips4_more4.py) and data/synth_tab_touch3.
Measured: (pending).
"""

from pathlib import Path

from fishjax.config import load_config


def get_config():  # stage 13's recipe from stage 13's weights
    base = load_config(Path(__file__).with_name("cpu_skips4_more.py"))
    return base.replace(init_from="experiments/tab/runs/cpu_skips4_more4/tab_weights.msgpack", seed=14)
