"""TAB stage 16z: stage 14's run (start stage 13, same schedule) trained on windows zoomed 0.85-2.2x
instead of 0.85-1.2x, so the same network can be run a second time, at about twice the scale, on
the parts of a frame where robots touch.

Why: five changes to the estimator's last layers did not bring the parts near another robot below
~2 native px (experiments/tab/README.md, "A cascade stage"); at 448x288 a robot is ~10 input px
wide.  This run asks whether the trunk places those parts better when it sees them larger.

    fishjax train tab --config experiments/tab/cpu_zoom2.py --workdir experiments/tab/runs/cpu_zoom2
    python experiments/tab/evaluate.py --weights experiments/tab/runs/cpu_zoom2/tab_weights.msgpack --name cpu_zoom2 --data data/synth_tab --no-real

Needs stage 13 (experiments/tab/cpu_skips4_more4.py) and data/synth_tab_touch3.  33 min here (beside
other work).  Measured (session 16; validation AP all / touching / apart): 0.916 / 0.853 / 0.978 at
448x288; 0.935 / 0.908 / 0.958 exported to 896x576 (2x), against stage 13's 0.956 / 0.915 / 0.992 at
448x288.  Negative, not bundled (experiments/tab/README.md, "Zoomed training").
"""

from pathlib import Path

from fishjax.config import load_config


def get_config():  # stage 13's recipe from stage 13's weights, zoomed up to 2.2x
    base = load_config(Path(__file__).with_name("cpu_skips4_more.py"))
    return base.replace(init_from="experiments/tab/runs/cpu_skips4_more4/tab_weights.msgpack", seed=16,
                        scale_range=(0.85, 2.2))
