"""TAB stage 14: stage 13 trained on for the same schedule once more, in a data order of its own.

Why: stage 13 (stage 12 continued) still gained +0.006 / +0.011 touching AP (seed 7 / validation).

    fishjax train tab --config experiments/tab/cpu_skips4_more5.py --workdir experiments/tab/runs/cpu_skips4_more5
    python experiments/tab/evaluate.py --weights experiments/tab/runs/cpu_skips4_more5/tab_weights.msgpack --name cpu_skips4_more5

Needs stage 13 (experiments/tab/cpu_skips4_more4.py) and data/synth_tab_touch3.
32 min here (beside other work).  Measured (session 12; AP all / touching / apart): seed 7 0.965
/ 0.928 / 0.989 (AP50 0.990); validation 0.956 / 0.916 / 0.993, against stage 13's 0.962 / 0.923 /
0.989 and 0.956 / 0.915 / 0.992.  Not bundled: equal to stage 13 on validation, further on 8 of the
12 tracking RMSE figures, and a false robot (0.08) back on the real sample3
(experiments/tab/README.md, "stages 12-13").
"""

from pathlib import Path

from fishjax.config import load_config


def get_config():  # stage 13's recipe from stage 13's weights
    base = load_config(Path(__file__).with_name("cpu_skips4_more.py"))
    return base.replace(init_from="experiments/tab/runs/cpu_skips4_more4/tab_weights.msgpack", seed=14)
