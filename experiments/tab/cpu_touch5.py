"""TAB stage 17n: stage 13 (the bundled weights) trained on for its schedule once more, on a touching
set with two more unseen seeds of touching stills (106, 107) beside stage 5's (103-105).

Why: stages 10-14 continued on the same 6640 stills and gained less each time (+0.005 touching AP on
seed 7 for stage 14); the parts lost where robots touch are a precision problem of the trunk, and
more distinct touching frames are the lever not yet pulled since stage 5 (experiments/tab/README.md,
"A cascade stage": "more and harder touching data").

    for s in 103 104 105 106 107; do fishjax synth --out data/synth_tab$s --seed $s --train-images 3000 --test-images 0 --train-frames 0 --test-frames 0; done
    python experiments/tab/touching_set.py --base data/synth_tab --extra data/synth_tab103 data/synth_tab104 data/synth_tab105 data/synth_tab106 data/synth_tab107 --out data/synth_tab_touch5
    fishjax train tab --config experiments/tab/cpu_touch5.py --workdir experiments/tab/runs/cpu_touch5
    python experiments/tab/evaluate.py --weights experiments/tab/runs/cpu_touch5/tab_weights.msgpack --name cpu_touch5 --no-real
    python experiments/tab/evaluate.py --weights experiments/tab/runs/cpu_touch5/tab_weights.msgpack --name val_cpu_touch5 --data data/synth_tab --no-real

Needs data/synth_tab (seed 100, see cpu_synth.py).  24 min here, alone.  Measured (session 17; AP
all / touching / apart): seed 7 0.963 / 0.923 / 0.989, validation 0.958 / 0.924 / 0.993, against
stage 13's 0.962 / 0.923 / 0.989 and 0.956 / 0.915 / 0.992.  Not bundled: nothing gained on seed 7,
tracking mixed (experiments/tab/README.md, "More touching stills, stage 17n").
"""

from pathlib import Path

from fishjax.config import load_config


def get_config():  # stage 13's recipe from stage 13's weights, on the larger touching set
    base = load_config(Path(__file__).with_name("cpu_skips4_more.py"))
    return base.replace(init_from="fishjax/weights/tab.msgpack", data="data/synth_tab_touch5", seed=18)
