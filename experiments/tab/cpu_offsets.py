"""TAB stage 14o (a candidate for the bundled weights): stage 14's run (stage 13 trained on, same
data, data order and schedule) with one change, a sub-cell offset head
(`TABConfig.keypoint_offsets`, zero at init) read at the heatmap peaks instead of the
log-parabola fit.  Stage 14 (cpu_skips4_more5.py, seed 14) is its control.

Why: in touching frames the parts within 14 native px of another robot are off by a median
2.6 / 1.7 / 2.6 px (head / body / tail; 0.5-0.7 px elsewhere), while the same parser on the
target heatmaps puts them at 0.00 px: where robots touch, the network's peaks are blurred and the
fit to their shape is biased (experiments/tab/README.md, "Near-contact precision").  A regressed
offset is learned from the image at the peak cell, so it need not inherit the blur.

    fishjax train tab --config experiments/tab/cpu_offsets.py --workdir experiments/tab/runs/cpu_offsets
    python experiments/tab/evaluate.py --weights experiments/tab/runs/cpu_offsets/tab_weights.msgpack --name cpu_offsets --no-real

Needs stage 13 (experiments/tab/cpu_skips4_more4.py) and data/synth_tab_touch3.  51 min wall here
beside a benchmarking job.  Measured (session 13), validation (seed 100) all / touching / apart AP:
0.928 / 0.871 / 0.978 (peaks by the offsets), 0.953 / 0.911 / 0.992 (the same outputs by the fit,
`--no-offsets`), against stage 14's 0.956 / 0.916 / 0.993: the offsets are less precise than the
fit everywhere.  Not bundled (experiments/tab/README.md, "Sub-cell offsets").
"""

from dataclasses import replace
from pathlib import Path

from fishjax.config import load_config


def get_config():  # stage 14 with the offset head
    base = load_config(Path(__file__).with_name("cpu_skips4_more5.py"))
    return base.replace(model=replace(base.model, keypoint_offsets=True))
