"""The bundled TAB (fishjax/weights/tab.msgpack), stage 16 of experiments/tab/bundled.py: stage 15
trained on realistic stills with touching robots oversampled, as stages 2-5 were on the prototype
renderer (the first line below takes stage 15 from git).

    mkdir -p experiments/real/runs/tab_realistic_more && git show 3d5ac50:fishjax/weights/tab.msgpack > experiments/real/runs/tab_realistic_more/tab_weights.msgpack

    fishjax synth --out data/synth_real202 --seed 202 --train-images 6000 --test-images 0 --train-frames 0 --test-frames 0
    fishjax synth --out data/synth_real203 --seed 203 --train-images 8000 --test-images 0 --train-frames 0 --test-frames 0
    (the same for seeds 204 and 205)
    fishjax synth --out data/synth_val201 --seed 201 --train-images 0 --test-images 150 --train-frames 0 --test-frames 0
    python experiments/tab/touching_set.py --base data/synth_real202 --extra data/synth_real203 data/synth_real204 data/synth_real205 --testing data/synth_val201 --out data/synth_real_touch
    fishjax train tab --config experiments/real/tab_realistic_touch.py --workdir experiments/real/runs/tab_realistic_touch

Why: on seed 201's validation stills the bundled TAB's touching frames hold nearly all the lost AP
(touching 0.826 without the refiner, `experiments/tab/touching_errors.py --data data/synth_val201`),
and parts within 14 px of another robot are off by a median 2.6 / 1.8 / 4.6 px (head / body / tail)
against 0.7-1.0 px elsewhere; parsed from the target heatmaps they are exact, so the error is in the
network's maps.  Stages 14 and 15 saw plain stills (34 % touching); this set is 77 % touching.

Same network, input (448x288), parsing and augmentation as stage 15; lr 3e-4 after 50 warm-up steps,
cut 4x at 1700 and 2100; validation (seed 201's 150 test stills, as for stage 15) every 800 steps.
Trained on synthetic frames only: the real samples are scored, never seen in training.
26 min here, alone on the machine (log: experiments/real/results/logs/tab_realistic_touch.jsonl).

Result, with the bundled refiner as `fishjax predict` runs them (stage 15 in brackets):
validation (seed 201's 150 stills) AP 0.923 (0.920), touching 0.876 (0.870), without the refiner
0.890 (0.884); 300 unseen stills of seed 7 AP 0.925 (0.923), touching 0.860 (0.856), apart 0.984
(0.981), AP50 0.990 (0.980); the real samples AP 0.685 (0.680), AP50 0.946 (0.942), PCK@5 0.938
(0.938), body / tail along the axis -1.8 / +0.3 px (-2.2 / +0.4).
"""

from pathlib import Path

from fishjax.config import load_config


def get_config():
    base = load_config(Path(__file__).with_name("tab_realistic_more.py"))
    return base.replace(
        data="data/synth_real_touch", init_from="experiments/real/runs/tab_realistic_more/tab_weights.msgpack", seed=29
    )
