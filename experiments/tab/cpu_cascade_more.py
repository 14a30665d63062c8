"""TAB stage 16c: stage 15c (the cascade stage) trained on for the same schedule once more, in a data
order of its own, as stages 10-14 continued theirs.

Why: of the five estimator changes, only the cascade was ahead of its control on both sets (+0.002 /
+0.004 touching AP), and each continuation of the skips gained ~0.005; this asks whether the cascade,
trained on, opens a lead worth its ~4 ms per frame.

    fishjax train tab --config experiments/tab/cpu_cascade_more.py --workdir experiments/tab/runs/cpu_cascade_more
    python experiments/tab/evaluate.py --weights experiments/tab/runs/cpu_cascade_more/tab_weights.msgpack --name val_cpu_cascade_more --data data/synth_tab --no-real

Needs stage 15c (experiments/tab/cpu_cascade.py) and data/synth_tab_touch3.  27 min here (beside a CI
run).  Measured (session 16; AP all / touching / apart): seed 7 0.965 / 0.927 / 0.989 (gap 0.062);
validation 0.962 / 0.932 / 0.993 (gap 0.061), against stage 15c's 0.966 / 0.930 / 0.989 and 0.957 /
0.921 / 0.992.  Not bundled: tracking mixed (5 of 9 RMSE closer), a false robot back on real
sample3, +4 ms per frame (experiments/tab/README.md, "The cascade trained on").
"""

from pathlib import Path

from fishjax.config import load_config


def get_config():  # stage 15c's recipe from stage 15c's weights
    base = load_config(Path(__file__).with_name("cpu_cascade.py"))
    return base.replace(init_from="experiments/tab/runs/cpu_cascade/tab_weights.msgpack", seed=17)
