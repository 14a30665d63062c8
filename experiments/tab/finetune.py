"""Fine-tune the bundled TAB weights on your own labels (the real dataset's layout).

    fishjax check /path/to/your-dataset
    fishjax train tab --config experiments/tab/finetune.py --workdir runs/finetune --set data=/path/to/your-dataset
    fishjax predict /path/to/your-dataset/testing/testImages.json --out preds.json --checkpoint runs/finetune
    fishjax eval pose --gt /path/to/your-dataset/testing/testImages.json --pred preds.json

The network, its anchors and every setting of training are the bundled model's (`model=None` takes the
config of the `init_from` weights); only the labels are yours.  If your camera shows the robots larger
or smaller than ours (`fishjax check` prints their median head-body-tail length; ours ~96 px in a
752x480 frame), the input is resized so they look as ours did, and parsing's gates are set to them
(`match_robot_length`; the weights file written at the end carries that input size, so `predict`
and `track --checkpoint` need nothing more).  The schedule is stage 13's of experiments/tab/bundled.py
(2000 steps at lr 5e-4 after 100 warm-up steps, halved on plateau, cut 4x at 1400 and 1800): 35 min on
this 2-core CPU; rerun the same command to resume.  `--set steps=...` for a shorter or longer run.  A
set without testing/testImages.json trains without the evaluation every 1000 steps (a warning says so).

Measured (experiments/tab/README.md, "Fine-tuning on your labels"; results/eval_finetune_s070.json):
on the seed-100 stills shrunk 0.7x (a higher camera; `rescaled_set.py`; trained at 640x416), scored on
the seed-7 stills shrunk alike: AP 0.955 (touching 0.911, apart 0.999), against 0.945 for the bundled
weights told the robots' length; validation 0.952 against 0.927.
"""

import importlib.util
from pathlib import Path


def get_config():
    spec = importlib.util.spec_from_file_location("fishjax_tab_bundled", Path(__file__).with_name("bundled.py"))
    bundled = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(bundled)
    return bundled.stage_config("stage13", Path(".")).replace(
        model=None, init_from="bundled", match_robot_length=True, data="data/mine", seed=18
    )
