"""TAB fine-tuned on frames of the renderer that draws robots as the real ones measure.

    fishjax synth --out data/synth_real200 --seed 200 --train-images 4000 --test-images 150 --train-frames 0 --test-frames 0
    fishjax train tab --config experiments/real/tab_realistic.py --workdir experiments/real/runs/tab_realistic
    python experiments/real/diagnose.py --weights experiments/real/runs/tab_realistic/tab_weights.msgpack --name tab_realistic

Starts from the bundled weights and keeps their network, input size (448x288) and parsing; the
schedule is the bundled fine-tuning one (2000 steps of 8 at lr 5e-4, cut 4x at 1400 and 1800).
Trained on synthetic frames only: the real samples are scored, never seen in training.
"""

from pathlib import Path

from fishjax.config import load_config


def get_config():
    base = load_config(Path(__file__).parents[1] / "tab" / "finetune.py")
    return base.replace(data="data/synth_real200", match_robot_length=False, seed=27)
