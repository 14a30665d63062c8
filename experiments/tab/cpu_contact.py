"""TAB stage 7 (a candidate for the bundled weights): stage 6's run (stage 5 trained on at 448x288,
same data, same data order, same schedule) with one change, the heatmap error weighted harder at the
keypoints that lie against, over or under another robot (`LossConfig.w_heatmap_contact`).

Why: the touching gap is the network's own missing peaks on parts within a few px of another
robot's midline (experiments/tab/README.md, "Parsing: the head is held to the rigid head's
length"); stage 4's peak weight (1 + 4 x target on every keypoint) was the largest single step
since stage 2 (+0.021 touching AP).  Here the keypoints within 8 input px of another robot's
labelled midline weigh 1 + 12 x target; every other pixel as in stage 6, so stage 6 is the control.

    python experiments/tab/export_at_input.py --weights experiments/tab/runs/cpu_touch3/tab_weights.msgpack \\
        --input-hw 288 448 --out experiments/tab/runs/cpu_touch3/tab_weights_448.msgpack
    fishjax train tab --config experiments/tab/cpu_contact.py --workdir experiments/tab/runs/cpu_contact
    python experiments/tab/evaluate.py --weights experiments/tab/runs/cpu_contact/tab_weights.msgpack --name cpu_contact

Needs stage 5 (experiments/tab/cpu_touch3.py) and data/synth_tab_touch3.
"""

from dataclasses import replace
from pathlib import Path

from fishjax.config import load_config


def get_config():  # stage 6 with the contact weight
    base = load_config(Path(__file__).with_name("cpu_448.py"))
    return base.replace(loss=replace(base.loss, w_heatmap_contact=8.0, contact_px=8.0))
