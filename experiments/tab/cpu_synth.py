"""The bundled TAB model: the `cpu` preset (half-width hard-swish B0 backbone) trained on synthetic stills.

    fishjax synth --out data/synth_tab --seed 100 --train-images 3000 --test-images 200 --train-frames 0 --test-frames 0
    fishjax train tab --config experiments/tab/cpu_synth.py --workdir experiments/tab/runs/cpu_synth
    cp experiments/tab/runs/cpu_synth/tab_weights.msgpack fishjax/weights/tab.msgpack

Training sees 256x192 windows of the 416x288 letterbox (zoom 0.85-1.2, flips, HSV jitter), ~3x
cheaper per robot than whole frames on this CPU; inference runs on the whole 416x288 frame (the
network is fully convolutional).  A killed run resumes from its last checkpoint (every 250 steps)
when the same command is run again.  Time and scores: experiments/tab/README.md.
"""

from fishjax.models.tab import PRESETS
from fishjax.tab.train import TrainConfig


def get_config() -> TrainConfig:
    return TrainConfig(
        model=PRESETS["cpu"],
        data="data/synth_tab",
        batch_size=8,
        crop_hw=(192, 256),
        scale_range=(0.85, 1.2),
        steps=7000,
        lr=8e-3,  # the paper's base lr, halved when the loss stops falling ...
        decay_steps=(4750, 5400),  # ... and cut 4x twice towards the end of this short run
        warmup_steps=300,
        plateau_every=200,
        plateau_patience=3,
        log_every=20,
        checkpoint_every=250,
        eval_every=1000,
        eval_images=100,
    )
