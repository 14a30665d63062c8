"""Rebuild the bundled TAB weights (fishjax/weights/tab.msgpack) from nothing, in a workdir you name.

    python experiments/tab/bundled.py --workdir W --dry-run   # the steps, datasets and commands
    python experiments/tab/bundled.py --workdir W             # all of it; rerun the same command to resume
    cp W/tab.msgpack fishjax/weights/tab.msgpack

The steps (STAGES below holds every stage's settings; `--dry-run` prints the commands):
1. Datasets (`fishjax synth`, ~4 min in all): W/data/synth_tab (seed 100: 3000 training stills,
   200 validation stills), W/data/synth_tab103, 104, 105 (3000 stills each), and three
   touching-oversampled training sets (`touching_set.py`): the 3000 stills of seed 100 plus the
   stills of 103 (touch), 103-104 (touch2), 103-105 (touch3) in which two robots touch.
2. Stages 1-5 at 416x288, each trained from the previous one's weights: stage 1 from random
   weights on seed 100's stills, stages 2-5 on sets with more touching stills, stage 4 on with the
   heatmap error weighted towards the keypoints (`LossConfig.w_heatmap_peak` 4).
3. Stage 5 exported to run at 448x288 (`export_at_input.py`: anchors and robot length rescaled).
4. Stage 9: the estimator reads the backbone's 1/16, 1/8 and 1/4 maps too (`estimator_skips`,
   zero-initialised projections, so its step 0 computes stage 5's maps); stages 10-13: the same
   2000-step schedule again from the previous stage, each in a data order of its own.
5. Stage 14: stage 13 on 4000 stills of the renderer that draws robots as the real ones measure
   (W/data/synth_real200, seed 200, with 150 validation stills; experiments/real/tab_realistic.py).
6. Stage 15: stage 14 for 2400 more steps at lr 3e-4 on 8000 new stills of that renderer
   (W/data/synth_real201, seed 201; experiments/real/tab_realistic_more.py).
7. Stage 16: stage 15's schedule again on realistic stills with touching robots oversampled: all 6000
   of seed 202 plus the touching stills of seeds 203-205 (W/data/synth_real_touch, 15703 stills, 77 %
   touching), validated on seed 201's test stills (experiments/real/tab_realistic_touch.py).
8. W/tab.msgpack = stage 16's weights; the recipe says whether its bytes equal the bundled file's.
(Stages 6-8 were measured and not bundled, hence the numbering; experiments/tab/README.md.)

Every stage is a `fishjax.tab.train.train_and_evaluate` run in W/runs/stageNN, which checkpoints
every 250 steps and resumes by itself; finished stages (their tab_weights.msgpack written) and
datasets are skipped.  `--until STEP` stops after that step; `--stage stageNN` runs one stage alone
(what the recipe runs for each).  `--tiny` runs the same steps on 24-still datasets, a tiny backbone
and 2 steps a stage (a check of the recipe itself, not a model: 17 min here on a loaded machine,
most of it compiling each stage's step).

Time here (2-core CPU; from the training logs in experiments/tab/results/logs/cpu_*.jsonl, which
ran under these configs' former names): stage 1 2 h 00 min, 2 1 h 36, 3 1 h 14, 4 1 h 15, 5 46 min,
9 27 min, 10-13 28-29 min each, 14 89 min, 15 ~60 min, 16 26 min (alone on the machine): ~12 h of
training, most of it beside other jobs.  Result (experiments/real/README.md; stage 16 with the bundled
refiner, as `fishjax predict` runs them): 300 unseen stills of seed 7 of the current renderer AP 0.925;
the four real samples AP 0.685, AP50 0.946, PCK@5 0.938.  Stage 13, on the stills of its own
renderer (experiments/tab/README.md; results/eval_cpu_skips4_more4.json): AP 0.962, AP50 0.990.

Two things differ from the runs as they were made, neither in what was trained: stage 1 was run in
four pieces as its schedule was extended (its log's start records); the lr schedule, data order and
step count it ended with are the ones here, so one uninterrupted run is the same recipe.  And the
robot length behind parsing's gates was not measured then: stage 1 keeps the 53.0 input px it had
(`fit_robot_length=False`), which is what the bundled file carries (57.08 at 448x288).
Regenerated with the current code, seed 100's 3000 stills give stage 1's nine anchors to the digit
(results/logs/cpu_synth_model_config.json), and seed 100 + the touching stills of 103 give stage 2's
4158 stills, 2347 of them touching, as its log counted (both at commit 5d2a7d7).

The datasets are what `fishjax synth` makes with the code that runs the recipe.  Stages 1-13 were
trained on the renderer and camera of commit 5d2a7d7; commit 442c37d changed both (robots drawn as
the real ones measure, camera scale 0.85-1.06x instead of 0.97-1.03x), and stage 14 was trained on
that and stages 15-16 on.  `--code DIR` runs the steps of stages 1-13 with the fishjax of another
checkout (stages 14-16 and their sets always run with this one's, `REALISTIC`), so this rebuilds the bundled recipe as it was made:

    mkdir ../fishjax-5d2a7d7 && git archive 5d2a7d7 fishjax | tar -x -C ../fishjax-5d2a7d7
    python experiments/tab/bundled.py --workdir W --code ../fishjax-5d2a7d7

Without `--code`, stages 1-13 train on the current renderer's stills: another model, the same recipe.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
from pathlib import Path

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parent))  # experiments/recipe.py
from recipe import FISHJAX, PY, ROOT, Step, code_env, compare, copy, run  # noqa: E402

BUNDLED = ROOT / "fishjax" / "weights" / "tab.msgpack"

# name -> (seed, training stills, test stills)
SYNTH = {
    "synth_tab": (100, 3000, 200),
    "synth_tab103": (103, 3000, 0),
    "synth_tab104": (104, 3000, 0),
    "synth_tab105": (105, 3000, 0),
    "synth_tab106": (106, 3000, 0),
    "synth_tab107": (107, 3000, 0),
    "synth_real200": (200, 4000, 150),
    "synth_real201": (201, 8000, 150),
    "synth_real202": (202, 6000, 0),
    "synth_real203": (203, 8000, 0),
    "synth_real204": (204, 8000, 0),
    "synth_real205": (205, 8000, 0),
}
# name -> (the dataset all of whose stills it takes, the datasets whose touching stills are added,
# the dataset whose test stills it is validated on)
TOUCHING = {
    "synth_tab_touch": ("synth_tab", ("synth_tab103",), "synth_tab"),
    "synth_tab_touch2": ("synth_tab", ("synth_tab103", "synth_tab104"), "synth_tab"),
    "synth_tab_touch3": ("synth_tab", ("synth_tab103", "synth_tab104", "synth_tab105"), "synth_tab"),
    "synth_tab_touch5": (
        "synth_tab",
        ("synth_tab103", "synth_tab104", "synth_tab105", "synth_tab106", "synth_tab107"),
        "synth_tab",
    ),
    "synth_real_touch": ("synth_real202", ("synth_real203", "synth_real204", "synth_real205"), "synth_real201"),
}

# Every stage's settings beyond COMMON (the TrainConfig fields of stage 1, the former cpu_synth.py).
# "init": the stage whose weights it starts from ("stage05@448": stage 5 exported at 448x288).
COMMON = dict(
    batch_size=8,
    crop_hw=(192, 256),
    scale_range=(0.85, 1.2),
    plateau_every=200,
    plateau_patience=3,
    log_every=20,
    checkpoint_every=250,
    eval_every=1000,
    eval_images=100,
)
_LATE = dict(
    data="synth_tab_touch3",
    input_hw=(288, 448),
    estimator_skips=(16, 8, 4),
    w_heatmap_peak=4.0,
    steps=2000,
    lr=5e-4,
    warmup_steps=100,
    decay_steps=(1400, 1800),
)
STAGES = {
    "stage01": dict(
        data="synth_tab",
        init=None,
        steps=7000,
        lr=8e-3,
        warmup_steps=300,
        decay_steps=(4750, 5400),
        seed=0,
        fit_robot_length=False,
    ),
    "stage02": dict(
        data="synth_tab_touch", init="stage01", steps=6000, lr=3e-3, warmup_steps=200, decay_steps=(3800, 5000), seed=1
    ),
    "stage03": dict(
        data="synth_tab_touch2",
        init="stage02",
        steps=4000,
        lr=1.5e-3,
        warmup_steps=150,
        decay_steps=(2600, 3500),
        seed=2,
    ),
    "stage04": dict(
        data="synth_tab_touch2",
        init="stage03",
        w_heatmap_peak=4.0,
        steps=3000,
        lr=1e-3,
        warmup_steps=100,
        decay_steps=(2000, 2600),
        seed=3,
    ),
    "stage05": dict(
        data="synth_tab_touch3",
        init="stage04",
        w_heatmap_peak=4.0,
        steps=2500,
        lr=8e-4,
        warmup_steps=100,
        decay_steps=(1700, 2200),
        seed=5,
    ),
    "stage09": dict(_LATE, init="stage05@448", seed=6),
    "stage10": dict(_LATE, init="stage09", seed=10),
    "stage11": dict(_LATE, init="stage10", seed=11),
    "stage12": dict(_LATE, init="stage11", seed=12),
    "stage13": dict(_LATE, init="stage12", seed=13),
    # The robots drawn as the real ones measure (commit 442c37d); experiments/real/tab_realistic.py.
    "stage14": dict(_LATE, data="synth_real200", init="stage13", seed=27),
    # 2400 more steps on 8000 new stills at a lower lr; experiments/real/tab_realistic_more.py.
    "stage15": dict(
        _LATE,
        data="synth_real201",
        init="stage14",
        steps=2400,
        lr=3e-4,
        warmup_steps=50,
        decay_steps=(1700, 2100),
        eval_every=800,
        seed=28,
    ),
}
# Stage 15's schedule on realistic stills with touching robots oversampled (77 %);
# experiments/real/tab_realistic_touch.py.
STAGES["stage16"] = dict(STAGES["stage15"], data="synth_real_touch", init="stage15", seed=29)
FINAL = "stage16"
# Made with this checkout's renderer even under `--code` (stages 1-13 were trained on 5d2a7d7's).
REALISTIC = {
    *(d for d in SYNTH if d.startswith("synth_real")),
    "synth_real_touch",
    "stage14",
    "stage15",
    "stage16",
}
TINY = dict(images=24, test_images=8, steps=2)  # --tiny: a check of the recipe, not a model


def weights_of(workdir: Path, init: str | None) -> str | None:
    if init is None:
        return None
    stage, _, at = init.partition("@")
    return str(workdir / "runs" / stage / (f"tab_weights_{at}.msgpack" if at else "tab_weights.msgpack"))


def stage_config(name: str, workdir: Path, tiny: bool = False):
    """The TrainConfig of stage `name` with its data and init_from in `workdir`."""
    from fishjax.models.tab import PRESETS
    from fishjax.tab.loss import LossConfig
    from fishjax.tab.train import TrainConfig

    s = dict(STAGES[name])
    model = dataclasses.replace(PRESETS["cpu"], **{k: s.pop(k) for k in ("input_hw", "estimator_skips") if k in s})
    loss = LossConfig(w_heatmap_peak=s.pop("w_heatmap_peak", 0.0))
    data, init = s.pop("data"), s.pop("init")
    cfg = TrainConfig(
        model=model,
        loss=loss,
        data=str(workdir / "data" / data),
        init_from=weights_of(workdir, init),
        **{**COMMON, **s},
    )
    if tiny:
        cfg = cfg.replace(
            model=dataclasses.replace(cfg.model, backbone="tiny"),
            steps=TINY["steps"],
            decay_steps=(),
            warmup_steps=1,
            checkpoint_every=1,
            log_every=1,
            batch_size=4,
        )
    return cfg


def dataset_steps(workdir: Path, names, tiny: bool = False) -> list[Step]:
    """Steps that make the synthetic and touching sets `names` (and the synthetic sets they need)."""
    need = []
    for n in names:
        base, extra, test = TOUCHING.get(n, (None, (), None))
        for d in (base, *extra, test, n):
            if d is not None and d not in need:
                need.append(d)
    need.sort(key=lambda d: (d in TOUCHING, list(SYNTH).index(d) if d in SYNTH else 0))
    steps = []
    for d in need:
        out = workdir / "data" / d
        if d in SYNTH:
            seed, n_train, n_test = SYNTH[d]
            if tiny:
                n_train, n_test = TINY["images"], TINY["test_images"] if n_test else 0
            split = out / ("testing/testImages.json" if n_test else "training/trainImages.json")
            steps.append(
                Step(
                    d,
                    split,
                    cmd=[
                        *FISHJAX,
                        "synth",
                        "--out",
                        str(out),
                        "--seed",
                        str(seed),
                        "--train-images",
                        str(n_train),
                        "--test-images",
                        str(n_test),
                        "--train-frames",
                        "0",
                        "--test-frames",
                        "0",
                    ],
                    what=f"seed {seed}: {n_train} training stills, {n_test} test stills",
                    here=d in REALISTIC,
                )
            )
        else:
            base, extra, test = TOUCHING[d]
            steps.append(
                Step(
                    d,
                    out / "training" / "trainImages.json",
                    cmd=[
                        *PY,
                        str(HERE / "touching_set.py"),
                        "--base",
                        str(workdir / "data" / base),
                        "--extra",
                        *(str(workdir / "data" / e) for e in extra),
                        "--testing",
                        str(workdir / "data" / test),
                        "--out",
                        str(out),
                    ],
                    what=f"{base}'s stills + the touching stills of " + ", ".join(extra),
                    here=d in REALISTIC,
                )
            )
    return steps


def steps_for(workdir: Path, tiny: bool = False) -> list[Step]:
    flag = ["--tiny"] if tiny else []
    steps = dataset_steps(workdir, sorted({STAGES[s]["data"] for s in STAGES}), tiny)
    for name, s in STAGES.items():
        cfg = stage_config(name, workdir, tiny)
        base = stage_config("stage01", workdir, tiny)
        diff = {
            f.name: getattr(cfg, f.name)
            for f in dataclasses.fields(cfg)
            if f.name not in ("data", "init_from", "model", "loss", "fit_robot_length")
            and getattr(cfg, f.name) != getattr(base, f.name)
        }
        if name == "stage01":  # the settings every later stage changes
            diff = {
                k: getattr(cfg, k)
                for k in ("steps", "lr", "warmup_steps", "decay_steps", "seed", "batch_size", "crop_hw", "scale_range")
            }
        beyond = {
            "input_hw": (cfg.model.input_hw, base.model.input_hw),
            "estimator_skips": (cfg.model.estimator_skips, ()),
            "w_heatmap_peak": (cfg.loss.w_heatmap_peak, 0.0),
        }
        extra = [f"{k}={v}" for k, (v, v0) in beyond.items() if v != v0]
        steps.append(
            Step(
                name,
                workdir / "runs" / name / "tab_weights.msgpack",
                cmd=[*PY, str(Path(__file__).resolve()), "--workdir", str(workdir), "--stage", name, *flag],
                what=f"data {s['data']}, from {s['init'] or 'random weights (cpu preset)'}: "
                + ", ".join(extra + [f"{k}={v}" for k, v in diff.items()]),
                here=name in REALISTIC,
            )
        )
        if name == "stage05":
            src = workdir / "runs" / "stage05" / "tab_weights.msgpack"
            steps.append(
                Step(
                    "stage05@448",
                    workdir / "runs" / "stage05" / "tab_weights_448.msgpack",
                    cmd=[
                        *PY,
                        str(HERE / "export_at_input.py"),
                        "--weights",
                        str(src),
                        "--input-hw",
                        "288",
                        "448",
                        "--out",
                        str(src.with_name("tab_weights_448.msgpack")),
                    ],
                    what="stage 5 run at 448x288 (anchors and robot length x 448/416)",
                )
            )
    steps.append(
        Step(
            "export",
            workdir / "tab.msgpack",
            what=f"copy W/runs/{FINAL}/tab_weights.msgpack",
            fn=copy(workdir / "runs" / FINAL / "tab_weights.msgpack", workdir / "tab.msgpack"),
        )
    )
    return steps


def train_stage(name: str, workdir: Path, tiny: bool) -> int:
    from fishjax.runtime import enable_compilation_cache
    from fishjax.tab.train import train_and_evaluate

    enable_compilation_cache()
    cfg = stage_config(name, workdir, tiny)
    last = train_and_evaluate(cfg, workdir / "runs" / name)
    print(json.dumps({"stage": name, **{k: v for k, v in last.items() if k in ("step", "loss", "eval")}}))
    return 0


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--workdir", required=True, type=Path, help="datasets, runs and the weights go here")
    p.add_argument("--dry-run", action="store_true", help="print the steps and their commands, run nothing")
    p.add_argument("--until", default=None, metavar="STEP", help="stop after this step (a name --dry-run prints)")
    p.add_argument("--stage", default=None, choices=sorted(STAGES), help="train this one stage (its init must exist)")
    p.add_argument("--tiny", action="store_true", help="tiny datasets, backbone and runs: checks the recipe")
    p.add_argument(
        "--code",
        default=None,
        metavar="DIR",
        help="run the steps with the fishjax of this checkout "
        "(e.g. a git worktree of the commit the bundled files were made with)",
    )
    a = p.parse_args(argv)
    workdir = a.workdir.absolute()
    if a.stage:
        return train_stage(a.stage, workdir, a.tiny)
    rc = run(steps_for(workdir, a.tiny), a.dry_run, a.until, env=code_env(a.code))
    if not a.dry_run and a.until is None:
        compare({workdir / "tab.msgpack": BUNDLED})
    return rc


if __name__ == "__main__":
    raise SystemExit(main())
