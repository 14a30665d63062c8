"""TAB stage 12: stage 11 trained on for the same schedule once more, in a data order of its own.

Why: stage 11 (stage 10 continued) still gained +0.003 / +0.009 touching AP (seed 7 / validation).

    fishjax train tab --config experiments/tab/cpu_skips4_more3.py --workdir experiments/tab/runs/cpu_skips4_more3
    python experiments/tab/evaluate.py --weights experiments/tab/runs/cpu_skips4_more3/tab_weights.msgpack --name cpu_skips4_more3

Needs stage 11 (experiments/tab/cpu_skips4_more2.py) and data/synth_tab_touch3.
~28 min of compute here (run beside stage 12h, 49 min wall).  Measured (session 12; AP all /
touching / apart): seed 7 0.959 / 0.916 / 0.989 (AP50 0.990); validation (seed 100) 0.946 / 0.904 /
0.990, against stage 11's 0.957 / 0.908 / 0.988 and 0.946 / 0.898 / 0.990.
"""

from pathlib import Path

from fishjax.config import load_config


def get_config():  # stage 11's recipe from stage 11's weights
    base = load_config(Path(__file__).with_name("cpu_skips4_more.py"))
    return base.replace(init_from="experiments/tab/runs/cpu_skips4_more2/tab_weights.msgpack", seed=12)
