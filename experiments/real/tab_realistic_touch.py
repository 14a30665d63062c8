"""Stage 16 candidate: the bundled TAB (stage 15) trained on realistic stills with touching robots
oversampled, as stages 2-5 were on the prototype renderer.

    fishjax synth --out data/synth_real202 --seed 202 --train-images 6000 --test-images 0 --train-frames 0 --test-frames 0
    fishjax synth --out data/synth_real203 --seed 203 --train-images 8000 --test-images 0 --train-frames 0 --test-frames 0
    (the same for seeds 204 and 205)
    fishjax synth --out data/synth_val201 --seed 201 --train-images 0 --test-images 150 --train-frames 0 --test-frames 0
    mkdir -p data/synth_real_touch && ln -s "$PWD/data/synth_val201/testing" data/synth_real_touch/testing
    python experiments/tab/touching_set.py --base data/synth_real202 --extra data/synth_real203 data/synth_real204 data/synth_real205 --out data/synth_real_touch
    fishjax train tab --config experiments/real/tab_realistic_touch.py --workdir experiments/real/runs/tab_realistic_touch

Why: on seed 201's validation stills the bundled TAB's touching frames hold nearly all the lost AP
(touching 0.826 without the refiner, `experiments/tab/touching_errors.py --data data/synth_val201`),
and parts within 14 px of another robot are off by a median 2.6 / 1.8 / 4.6 px (head / body / tail)
against 0.7-1.0 px elsewhere; parsed from the target heatmaps they are exact, so the error is in the
network's maps.  Stages 14 and 15 saw plain stills (34 % touching); this set is ~75 % touching.

Same network, input (448x288), parsing and augmentation as stage 15; lr 3e-4 after 50 warm-up steps,
cut 4x at 1700 and 2100; validation (seed 201's 150 test stills, as for stage 15) every 800 steps.
Trained on synthetic frames only: the real samples are scored, never seen in training.
"""

from pathlib import Path

from fishjax.config import load_config


def get_config():
    base = load_config(Path(__file__).with_name("tab_realistic_more.py"))
    return base.replace(data="data/synth_real_touch", init_from="bundled", seed=29)
