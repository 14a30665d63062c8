"""TAB smoke run: the tiny backbone on a few synthetic images, to check the training loop end to end.

    fishjax synth --out data/synth_small --seed 0 --train-images 64 --test-images 16 --train-frames 0 --test-frames 0
    fishjax train tab --config experiments/tab/tiny_smoke.py --workdir runs/tab_tiny

Takes ~5 minutes on 2 CPU cores (most of it compiling). Expected: the loss falls steadily; AP stays
near 0 (far too few steps to learn keypoints). Used by tests with --set overrides for a 2-step run.
"""

from fishjax.models.tab import TABConfig
from fishjax.tab.train import TrainConfig


def get_config() -> TrainConfig:
    return TrainConfig(
        model=TABConfig(backbone="tiny"),
        data="data/synth_small",
        batch_size=4,
        steps=200,
        lr=2e-3,
        warmup_steps=20,
        log_every=10,
        checkpoint_every=50,
        eval_every=100,
        eval_images=16,
    )
