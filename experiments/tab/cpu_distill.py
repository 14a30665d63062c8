"""TAB stage 14d: stage 14's run (stage 13 trained on for its schedule once more, data order seed 14)
with one change, the network also learns stage 13's flip-averaged heatmaps and PAFs.

Why: averaging each image with its mirror at test time lifts stage 13's touching AP by +0.010 on the
seed-7 stills (experiments/tab/README.md, "Flip averaging at test time") at 1.5x the time; a network
that learns the averaged maps would have some of that in one pass, and might gain again with the mirror.
The teacher (stage 13, inference mode) sees each training window and its mirror; its averaged maps are
a second target beside the labels' (`distill_from`, `LossConfig.w_distill` = 1, weighted as the labels').
Stage 14 (`cpu_skips4_more5.py`) is its control: same start, data order and schedule.

    fishjax train tab --config experiments/tab/cpu_distill.py --workdir experiments/tab/runs/cpu_distill
    python experiments/tab/evaluate.py --weights experiments/tab/runs/cpu_distill/tab_weights.msgpack --name cpu_distill [--flip]

Needs data/synth_tab_touch3 (see the README's retrain commands).  26 min here.  Measured (session 18;
AP all / touching / apart): seed 7 0.963 / 0.924 / 0.989, with --flip 0.966 / 0.929 / 0.989;
validation 0.955 / 0.914 / 0.992.  Below its control (stage 14: 0.965 / 0.928 / 0.989 and 0.956 /
0.916 / 0.993) and below stage 13 with the mirror (0.968 / 0.933): not bundled.
"""

from dataclasses import replace
from pathlib import Path

from fishjax.config import load_config


def get_config():
    base = load_config(Path(__file__).with_name("cpu_skips4_more5.py"))
    return base.replace(init_from="bundled", distill_from="bundled", loss=replace(base.loss, w_distill=1.0))
