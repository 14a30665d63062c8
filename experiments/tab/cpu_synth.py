"""Train TAB from random weights on your labels: the `cpu` preset with stage 1 of the bundled recipe.

    fishjax synth --out data/synth_tab --seed 100 --train-images 3000 --test-images 200 --train-frames 0 --test-frames 0
    fishjax train tab --config experiments/tab/cpu_synth.py --workdir runs/tab_scratch [--set data=/path/to/dataset]

Stage 1 of experiments/tab/bundled.py (its settings live there), on `data` (default: the seed-100
stills above): 7000 steps of 8 windows of 256x192 of the 416x288 letterbox (zoom 0.85-1.2, flips,
HSV jitter), Adam at the paper's 8e-3 after 300 warm-up steps, halved on plateau, cut 4x at 4750 and
5400.  The anchors and the robot length behind parsing's gates are measured on the training labels
before step 0 (the bundled recipe keeps the 53.0 px its stage 1 had).  A rerun in the same workdir
resumes from the last checkpoint (every 250 steps).  2 h 00 min here; on the 300 unseen stills of
seed 7, AP 0.859, AP50 0.960, touching frames 0.723 (results/eval_cpu_synth.json).  The bundled
weights go on from here for 9 more stages; to start from them instead: finetune.py.
"""

import importlib.util
from pathlib import Path


def get_config():
    spec = importlib.util.spec_from_file_location("fishjax_tab_bundled", Path(__file__).with_name("bundled.py"))
    bundled = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(bundled)
    return bundled.stage_config("stage01", Path(".")).replace(fit_robot_length=True)
