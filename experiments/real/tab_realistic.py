"""Stage 14 of the bundled TAB (experiments/tab/bundled.py; `tab_realistic_more.py` is stage 15):
stage 13 fine-tuned on frames of the renderer that draws robots as the real ones measure.

    mkdir -p runs/stage13 && git show 5d2a7d7:fishjax/weights/tab.msgpack > runs/stage13/tab.msgpack
    fishjax synth --out data/synth_real200 --seed 200 --train-images 4000 --test-images 150 --train-frames 0 --test-frames 0
    fishjax train tab --config experiments/real/tab_realistic.py --workdir experiments/real/runs/tab_realistic
    python experiments/real/diagnose.py --weights experiments/real/runs/tab_realistic/tab_weights.msgpack --name tab_realistic

Stage 13 is the TAB bundled at commit 5d2a7d7 (the first line takes it from git).  This is stage 14 of
the bundled recipe, which makes all of it from nothing: `python experiments/tab/bundled.py --workdir W
--code DIR` with DIR a checkout of 5d2a7d7 (stages 1-13 were trained on its renderer, ~9 h).  89 min here beside other jobs.  Result (experiments/real/README.md):
real samples AP 0.588, AP50 0.942, PCK@5 0.908; the current renderer's seed-7 stills AP 0.796.

Starts from stage 13's weights (`init_from`) and keeps their network, input size (448x288) and
parsing; the schedule is the bundled fine-tuning one (2000 steps of 8 at lr 5e-4, cut 4x at 1400 and 1800).
Trained on synthetic frames only: the real samples are scored, never seen in training.
"""

from pathlib import Path

from fishjax.config import load_config


def get_config():
    base = load_config(Path(__file__).parents[1] / "tab" / "finetune.py")
    return base.replace(
        data="data/synth_real200", init_from="runs/stage13/tab.msgpack", match_robot_length=False, seed=27
    )
