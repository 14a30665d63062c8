"""TAB stage 9 (a candidate for the bundled weights): stage 8's run with one more skip, the
backbone's 1/4 map added to the estimator's last stage (`estimator_skips=(16, 8, 4)`); stage 8 is
its control (same start, stage 5, same data, data order and schedule).

Why: stage 8's skips (1/16, 1/8) gained +0.018 / +0.020 touching AP (seed 7 / validation) over its
own control.  At 1/8 a cell is still ~13 native px; the heads lost where robots touch are a few px
off (experiments/tab/README.md, "Stage 8").

    fishjax train tab --config experiments/tab/cpu_skips4.py --workdir experiments/tab/runs/cpu_skips4
    python experiments/tab/evaluate.py --weights experiments/tab/runs/cpu_skips4/tab_weights.msgpack --name cpu_skips4

Needs stage 5 at 448x288 (see cpu_skips.py) and data/synth_tab_touch3.  27 min 23 s here.
Measured (session 11; AP all / touching / apart): seed 7 0.948 / 0.897 / 0.986 (AP50 0.990);
validation (seed 100) 0.933 / 0.876 / 0.987, against stage 8's 0.944 / 0.888 / 0.987 and 0.928 /
0.869 / 0.988.  `fishjax bench tab`, alternating with stage 5: 28.9 and 31.5 ms (stage 5: 35.1,
31.9).
"""

from dataclasses import replace
from pathlib import Path

from fishjax.config import load_config


def get_config():  # stage 8 with the 1/4 skip
    base = load_config(Path(__file__).with_name("cpu_skips.py"))
    return base.replace(model=replace(base.model, estimator_skips=(16, 8, 4)))
