"""Stage 15 of the bundled TAB (experiments/tab/bundled.py; stage 16 is `tab_realistic_touch.py`): 2400 more
steps on 8000 new stills of the realistic renderer (seed 201), from the weights `tab_realistic.py`
made (stage 14; the first line below takes them from git).

    mkdir -p experiments/real/runs/tab_realistic && git show 40851dc:fishjax/weights/tab.msgpack > experiments/real/runs/tab_realistic/tab_weights.msgpack

    fishjax synth --out data/synth_real201 --seed 201 --train-images 8000 --test-images 150 --train-frames 0 --test-frames 0
    fishjax train tab --config experiments/real/tab_realistic_more.py --workdir experiments/real/runs/tab_realistic_more
    python experiments/real/diagnose.py --weights experiments/real/runs/tab_realistic_more/tab_weights.msgpack --name tab_realistic_more

Same network, input (448x288), parsing and augmentation as `tab_realistic.py`; a lower learning rate
(3e-4 after 50 warm-up steps, cut 4x at 1700 and 2100), a validation score every 800 steps on the set's
150 test stills.  Trained on synthetic frames only: the real samples are scored, never seen in training.
~1 h here beside other jobs (log: experiments/real/results/logs/tab_realistic_more.jsonl).

Result: validation (seed 201's 150 stills) AP 0.847 at steps 800, 1600 and 2400 alike; the real
samples AP 0.602, AP50 0.942, PCK@5 0.908, body / tail -1.5 / 0.0 px along the axis (stage 14: 0.588,
0.942, 0.908, -2.0 / -0.3); 300 unseen stills of seed 7: AP 0.807, touching 0.698, apart 0.901 (stage
14: 0.796, 0.686, 0.891).
"""

from pathlib import Path

from fishjax.config import load_config


def get_config():
    base = load_config(Path(__file__).with_name("tab_realistic.py"))
    return base.replace(
        data="data/synth_real201",
        init_from="experiments/real/runs/tab_realistic/tab_weights.msgpack",
        steps=2400,
        lr=3e-4,
        warmup_steps=50,
        decay_steps=(1700, 2100),
        eval_every=800,
        seed=28,
    )
