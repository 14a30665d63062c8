"""TAB stage 14r (a candidate for the bundled weights): stage 14's run (stage 13 trained on, same
data, data order and schedule) with one change, a 3x3 offset head that corrects the heatmap fit
(`TABConfig.keypoint_offsets`, `offset_residual`, `offset_kernel=3`): trained against the label
minus the log-parabola fit of the network's own heatmap (stop-gradient) at its peak cells within
1.5 cells of a keypoint (where the parser reads it), and added to the fit by the parser.  Zero at init, so step 0 parses as stage 13.
Stage 14 (cpu_skips4_more5.py, seed 14) is its control, and the same weights parsed without the
head (`evaluate.py --no-offsets`) tell the head's part from the training's.

Why: stage 14o's offsets, which replaced the fit, were less precise than it everywhere (0.75 vs
0.47 px on parts away from contact).  Near contact the fit is biased: a part with a same-type part
of another robot 10-20 px away is off by a median 4.2 px, +1.4 px toward it (experiments/tab/
README.md, "Sub-cell offsets").  A correction keeps the fit where it is right and can learn that bias.

    fishjax train tab --config experiments/tab/cpu_refine.py --workdir experiments/tab/runs/cpu_refine
    python experiments/tab/evaluate.py --weights experiments/tab/runs/cpu_refine/tab_weights.msgpack --name val_cpu_refine --data data/synth_tab --no-real

Needs stage 13 (experiments/tab/cpu_skips4_more4.py) and data/synth_tab_touch3.  35 min here.
Measured (session 13; AP all / touching / apart): seed 7 0.964 / 0.925 / 0.989, by the fit alone
0.965 / 0.927 / 0.989; validation (seed 100) 0.956 / 0.919 / 0.993, by the fit alone 0.955 / 0.915
/ 0.993, against stage 14's 0.965 / 0.928 / 0.989 and 0.956 / 0.916 / 0.993: within noise.  Not
bundled (experiments/tab/README.md, "Sub-cell offsets").
"""

from dataclasses import replace
from pathlib import Path

from fishjax.config import load_config


def get_config():  # stage 14 with the fit-correcting offset head
    base = load_config(Path(__file__).with_name("cpu_skips4_more5.py"))
    return base.replace(model=replace(base.model, keypoint_offsets=True, offset_residual=True, offset_kernel=3))
