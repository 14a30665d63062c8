"""TAB training loop: a few steps of a tiny model, resume, data order, data parallelism, predict."""

import json
import os
import subprocess
import sys

import numpy as np
import pytest

from fishjax.cli import main

TINY = [
    "model.backbone='tiny'",
    "model.detector_features=(16, 16, 16)",
    "model.estimator_features=(16, 16, 16)",
    "model.detector_blocks=1",
    "batch_size=2",
    "log_every=1",
    "checkpoint_every=2",
    "eval_every=0",
    "warmup_steps=1",
]
CONFIG = "experiments/tab/tiny_smoke.py"


@pytest.fixture(scope="module")
def data(tmp_path_factory):
    root = tmp_path_factory.mktemp("tabdata")
    assert (
        main(
            [
                "synth",
                "--out",
                str(root),
                "--seed",
                "3",
                "--train-images",
                "8",
                "--test-images",
                "4",
                "--train-frames",
                "0",
                "--test-frames",
                "0",
                "--quiet",
            ]
        )
        == 0
    )
    return root


def _train(data, workdir, steps, extra=()):
    return main(
        [
            "train",
            "tab",
            "--config",
            CONFIG,
            "--workdir",
            str(workdir),
            "--quiet",
            "--set",
            f"data='{data}'",
            f"steps={steps}",
            *TINY,
            *extra,
        ]
    )


@pytest.mark.slow  # trains, resumes and fine-tunes
def test_train_resume_and_predict(data, tmp_path, capsys):
    work = tmp_path / "run"
    assert _train(data, work, 2) == 0
    log = [json.loads(line) for line in (work / "log.jsonl").read_text().splitlines()]
    assert [r["step"] for r in log if r["kind"] == "train"] == [1, 2]
    assert np.isfinite(log[-1]["loss"])
    # The robot length parsing uses was measured on the training labels, in input px.
    from fishjax.data import load_split
    from fishjax.data.pipeline import letterbox_params

    heads = [
        np.linalg.norm(k[0, :2] - k[1, :2]) * letterbox_params((s.width, s.height), (416, 288)).scale
        for s in load_split(data, "trainImages").samples
        for k in s.keypoints
        if (k[:2, 2] > 0).all()
    ]
    fitted = json.loads((work / "model_config.json").read_text())["robot_length_px"]
    assert fitted == pytest.approx(np.median(heads) / 0.55, abs=0.01) and 45 < fitted < 60
    assert (work / "loss.png").is_file() and (work / "tab_weights.msgpack").is_file()
    # A rerun in the same workdir resumes at step 2 and goes on.
    assert _train(data, work, 3) == 0
    log = [json.loads(line) for line in (work / "log.jsonl").read_text().splitlines()]
    assert [r["step"] for r in log if r["kind"] == "start"] == [0, 2]
    assert [r["step"] for r in log if r["kind"] == "train"] == [1, 2, 3]
    # predict with the run's weights writes COCO results (possibly empty for an untrained net).
    out = tmp_path / "preds.json"
    assert (
        main(
            [
                "predict",
                str(data / "testing" / "testImages.json"),
                "--out",
                str(out),
                "--checkpoint",
                str(work),
                "--quiet",
            ]
        )
        == 0
    )
    assert isinstance(json.loads(out.read_text()), list)
    assert (
        main(
            [
                "predict",
                str(data / "testing" / "testImages"),
                "--out",
                str(out),
                "--checkpoint",
                str(work),
                "--robot-length",
                "80",
                "--quiet",
            ]
        )
        == 0
    )  # a folder, robots told smaller than labelled
    assert isinstance(json.loads(out.read_text()), list)
    capsys.readouterr()  # an untrained network finds no robot to measure: a clear error, not a guess
    assert (
        main(
            [
                "predict",
                str(data / "testing" / "testImages"),
                "--out",
                str(out),
                "--checkpoint",
                str(work),
                "--robot-length",
                "auto",
                "--quiet",
            ]
        )
        != 0
    )
    assert "cannot measure it; pass --robot-length PX" in capsys.readouterr().err
    _check_weights_files(data, work, tmp_path, capsys)


def test_a_set_without_a_testing_split_trains_without_evaluation(data, tmp_path, capsys):
    """The labels' testing split is missing: said at the start (a warning line on stderr), and
    training runs to the end (the evaluation would otherwise fail at its first step)."""
    import shutil

    shutil.copytree(data / "training", tmp_path / "only" / "training")
    assert _train(tmp_path / "only", tmp_path / "run", 2, ["eval_every=1"]) == 0
    err = capsys.readouterr().err
    assert "warning: " in err and "no testImages split to evaluate on" in err
    log = [json.loads(line) for line in (tmp_path / "run" / "log.jsonl").read_text().splitlines()]
    assert [r["step"] for r in log if r["kind"] == "train"] == [1, 2] and not any(r["kind"] == "eval" for r in log)


def _check_weights_files(data, work, tmp_path, capsys):
    """export_checkpoint = the run's weights; other configs' weights are refused by name; bench runs."""
    import jax
    from flax import serialization

    from fishjax.tab.bench import bench_tab
    from fishjax.tab.predict import Predictor
    from fishjax.tab.weights import export_checkpoint, load_weights

    _, final = load_weights(work / "tab_weights.msgpack")
    _, exported = load_weights(export_checkpoint(work, tmp_path / "exported.msgpack"))
    jax.tree.map(np.testing.assert_array_equal, exported, final)

    payload = serialization.msgpack_restore((work / "tab_weights.msgpack").read_bytes())
    config = json.loads(payload["config"])
    config["estimator_features"] = [32, 16, 16]  # a config these weights were not trained with
    payload["config"] = json.dumps(config)
    other = tmp_path / "other.msgpack"
    other.write_bytes(serialization.msgpack_serialize(payload))
    with pytest.raises(ValueError, match=r"do not fit the model config.*estimator.*shape"):
        Predictor.from_file(other)
    not_tab = tmp_path / "not_tab.msgpack"
    not_tab.write_bytes(serialization.msgpack_serialize({"params": payload["params"]}))
    with pytest.raises(ValueError, match="not a fishjax TAB weights file"):
        Predictor.from_file(not_tab)

    # init_from: a new run starts from these weights (and their anchors); other shapes are refused.
    src = work / "tab_weights.msgpack"
    assert _train(data, tmp_path / "ft", 0, [f"init_from='{src}'"]) == 0
    init_cfg, started = load_weights(tmp_path / "ft" / "tab_weights.msgpack")
    jax.tree.map(np.testing.assert_array_equal, started, final)
    assert init_cfg.anchors == load_weights(src)[0].anchors
    capsys.readouterr()
    assert _train(data, tmp_path / "ft2", 1, [f"init_from='{src}'", "model.estimator_features=(32, 16, 16)"]) != 0
    assert "its model config differs" in capsys.readouterr().err
    # ... but may grow estimator skips, which start at zero.
    assert _train(data, tmp_path / "ft3", 0, [f"init_from='{src}'", "model.estimator_skips=(16, 8)"]) == 0
    grown_cfg, grown = load_weights(tmp_path / "ft3" / "tab_weights.msgpack")
    skips = {k: grown["params"]["estimator"].pop(k) for k in ("skip16", "skip8")}
    assert grown_cfg.estimator_skips == (16, 8) and all(not np.any(v["kernel"]) for v in skips.values())
    assert json.loads((tmp_path / "ft3" / "model_config.json").read_text())["estimator_skips"] == [16, 8]
    jax.tree.map(np.testing.assert_array_equal, grown, final)
    # Distillation: the teacher's flip-averaged maps are a second target, its loss logged.
    assert _train(data, tmp_path / "ft9", 1, [f"init_from='{src}'", f"distill_from='{src}'", "loss.w_distill=1.0"]) == 0
    rec = [json.loads(line) for line in (tmp_path / "ft9" / "log.jsonl").read_text().splitlines()][-1]
    assert rec["kind"] == "train" and np.isfinite(rec["distill_heatmap"]) and rec["distill_heatmap"] > 0

    # Fine-tuning: model=None takes the weights' own config; match_robot_length sizes the input to the
    # labels' robots.  Weights that say they were trained on robots 0.7x as long as these run at ~0.7x.
    small = dict(config, estimator_features=[16, 16, 16])
    small["robot_length_px"] = 0.7 * config["robot_length_px"]
    payload["config"] = json.dumps(small)
    (tmp_path / "small.msgpack").write_bytes(serialization.msgpack_serialize(payload))
    assert (
        _train(
            data,
            tmp_path / "ft6",
            0,
            ["model=None", f"init_from='{tmp_path / 'small.msgpack'}'", "match_robot_length=True"],
        )
        == 0
    )
    matched = json.loads((tmp_path / "ft6" / "model_config.json").read_text())
    assert matched["input_hw"] == [192, 288]  # 0.7 x 416 = 291 -> 288; the frame's height at that scale
    zoom = 288 / 416  # the letterbox of 752x480 into 288x192 is width-limited
    assert matched["robot_length_px"] == pytest.approx(config["robot_length_px"] * zoom, abs=0.05)
    assert _train(data, tmp_path / "ft7", 0, ["model=None", "init_from='bundled'"]) == 0
    assert load_weights(tmp_path / "ft7" / "tab_weights.msgpack")[0] == load_weights(None)[0]
    capsys.readouterr()
    assert _train(data, tmp_path / "ft8", 0, ["model=None"]) != 0
    assert "set init_from" in capsys.readouterr().err

    jpegs = [p.read_bytes() for p in sorted((data / "testing" / "testImages").glob("*.jpg"))[:2]]
    r = bench_tab(work, frames=jpegs, reps=1)
    assert r["frames"] == 2 and r["compile_s"] > 0
    parts = r["decode_ms"] + r["resize_ms"] + r["network_ms"] + r["parse_ms"]
    assert 0 < r["tab_full_ms"] and abs(r["tab_full_ms"] - parts) < 0.5 * parts + 1


def test_resumed_data_order_is_the_same(data):
    from fishjax.config import load_config
    from fishjax.data import load_split
    from fishjax.tab.train import _Batches

    cfg = load_config(CONFIG, [f"data='{data}'", *TINY])
    coco = load_split(data, "trainImages")
    fresh = _Batches(coco, cfg, cfg.model).from_step(0)
    batches = [next(fresh) for _ in range(6)]  # crosses an epoch boundary (4 batches per epoch)
    for k in (1, 4, 5):
        resumed = next(_Batches(coco, cfg, cfg.model).from_step(k))
        for name in ("image", "keypoints", "yolo0"):
            np.testing.assert_array_equal(resumed[name], batches[k][name])


@pytest.mark.slow  # two CPU devices in a subprocess
def test_two_devices_give_the_same_loss_as_one(data, tmp_path):
    script = f"""
import json, sys, jax
from fishjax.config import load_config
from fishjax.data import load_split
from fishjax.tab.train import _Batches, make_state_and_step
from fishjax.training import parallel
cfg = load_config({CONFIG!r}, {[f"data='{data}'", *TINY, "model.detector_blocks=0"]!r})  # a third less to compile
coco = load_split({str(data)!r}, "trainImages")
init_state, step, _ = make_state_and_step(cfg, cfg.model)
mesh = parallel.data_mesh()
state = parallel.replicate(init_state(jax.random.key(0)), mesh)
batch = parallel.shard_batch(next(_Batches(coco, cfg, cfg.model).from_step(0)), mesh)
_, m = step(state, batch)
print(json.dumps({{"devices": len(jax.devices()), "loss": float(m["loss"])}}))
"""
    procs = {
        n: subprocess.Popen(
            [sys.executable, "-c", script],
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
            env=dict(os.environ, XLA_FLAGS=f"--xla_force_host_platform_device_count={n}", FISHJAX_CACHE="off"),
        )
        for n in (1, 2)
    }  # side by side: each is one compile, mostly on one core
    losses = {}
    try:
        for n, proc in procs.items():
            out, err = proc.communicate(timeout=600)
            assert proc.returncode == 0, err
            r = json.loads(out.strip().splitlines()[-1])
            assert r["devices"] == n
            losses[n] = r["loss"]
    finally:
        for proc in procs.values():
            proc.kill()
    assert losses[2] == pytest.approx(losses[1], rel=1e-4)


def test_parsing_follows_the_models_robot_length():
    """Predictor.parse gates limbs by its model's robot_length_px: robots 0.6x the default length
    come out right under a model that says so, and with parts misplaced under the default 53 px."""
    import dataclasses

    import jax

    from fishjax.data.pipeline import letterbox_params
    from fishjax.models.tab import TABConfig, make_tab
    from fishjax.ops.heatmaps import keypoint_heatmaps, paf_targets
    from fishjax.tab.predict import Predictor

    k = 0.6
    truth = []
    for head, angle, bend in (((60, 80), 15.0, 30.0), ((300, 200), 200.0, -25.0)):
        a, b = np.deg2rad(angle), np.deg2rad(angle + bend)
        body = np.add(head, k * 0.55 * 53 * np.array([np.cos(a), np.sin(a)]))
        tail = body + k * 0.45 * 53 * np.array([np.cos(b), np.sin(b)])
        truth.append(np.array([[*head, 2], [*body, 2], [*tail, 2]], float))
    kps, mask = np.stack(truth), np.ones(2, bool)
    outputs = {
        "heatmaps": keypoint_heatmaps(kps, mask, (72, 104), 4, 4.0)[None],
        "pafs": paf_targets(kps, mask, (72, 104), 4, 4.0)[None],
    }
    cfg = TABConfig(backbone="tiny", detector=False, estimator_features=(16, 16, 16), robot_length_px=k * 53.0)
    variables = jax.jit(make_tab(cfg).init)(jax.random.key(0), np.zeros((1, 288, 416, 3), np.float32))
    lb = letterbox_params((752, 480))
    own = Predictor(cfg, variables).parse(outputs, 0, lb)
    default = Predictor(dataclasses.replace(cfg, robot_length_px=53.0), variables).parse(outputs, 0, lb)
    want = [t[:, :2] / lb.scale for t in kps]  # native px, heads left to right
    got = sorted((r["keypoints"][:, :2] for r in own), key=lambda p: p[0, 0])
    assert len(got) == 2 and all(np.abs(g - w).max() < 1.0 for g, w in zip(got, want))
    # The default refuses the short tail limbs (filling places them a default limb away) and pushes
    # the short heads out to a default head's length: every robot has a part > 10 native px off.
    got = sorted((r["keypoints"][:, :2] for r in default), key=lambda p: p[0, 0])
    assert len(got) == 2 and all(not np.linalg.norm(g - w, axis=1).max() < 10.0 for g, w in zip(got, want))


def test_a_model_told_the_robot_length_runs_where_robots_look_as_trained():
    """at_robot_length: robots 0.7x as long (a higher camera) get an input ~1/0.7x as large, in
    multiples of 32, on which they measure what the network was trained on; the gates and anchors
    are what the robots then measure; the trained length gives the trained input; a bad length raises."""
    from fishjax.data.pipeline import letterbox_params
    from fishjax.models.tab import TABConfig
    from fishjax.tab.predict import at_robot_length

    cfg = TABConfig(backbone="tiny", detector=False, estimator_features=(16, 16, 16))  # 416x288, 53 px
    trained = cfg.robot_length_px / letterbox_params((752, 480), (416, 288)).scale  # ~96 native px
    same = at_robot_length(cfg, trained)
    assert same.input_hw == cfg.input_hw and np.isclose(same.robot_length_px, cfg.robot_length_px)
    for length, frame in ((0.7 * trained, (752, 480)), (1.3 * trained, (752, 480)), (0.5 * trained, (1280, 720))):
        got = at_robot_length(cfg, length, frame)
        h, w = got.input_hw
        assert h % 32 == 0 and w % 32 == 0
        scale = letterbox_params(frame, (w, h)).scale
        assert np.isclose(got.robot_length_px, length * scale)  # the gates: what the robots measure
        assert abs(got.robot_length_px / cfg.robot_length_px - 1) < 0.07  # ... near the trained size
        ratio = got.robot_length_px / cfg.robot_length_px
        assert np.allclose(np.asarray(got.anchors), np.asarray(cfg.anchors) * ratio)
    assert at_robot_length(cfg, 0.7 * trained).input_hw == (384, 608)  # scale 0.8: 0.553 / 0.7 = 0.790 wanted
    with pytest.raises(ValueError, match="robot length"):
        at_robot_length(cfg, 0.0)


def test_a_model_run_at_another_input_size_parses_robots_in_native_px():
    """at_input_size: anchors and robot length follow the letterbox's zoom (752x480 -> 448x288:
    x1.077), the config refuses sizes the 1/32 map cannot tile, and robots drawn at the new scale
    parse back to their native-pixel keypoints."""
    import jax

    from fishjax.data.pipeline import letterbox_params
    from fishjax.models.tab import TABConfig, make_tab
    from fishjax.ops.heatmaps import keypoint_heatmaps, paf_targets
    from fishjax.tab.predict import Predictor, at_input_size

    cfg = TABConfig(backbone="tiny", detector=False, estimator_features=(16, 16, 16))
    big = at_input_size(cfg, (288, 448))
    zoom = (448 / 752) / (416 / 752)
    assert big.input_hw == (288, 448)
    assert np.isclose(big.robot_length_px, cfg.robot_length_px * zoom)
    assert np.allclose(np.asarray(big.anchors), np.asarray(cfg.anchors) * zoom)
    with pytest.raises(ValueError, match="multiples of 32"):
        at_input_size(cfg, (288, 440))

    lb = letterbox_params((752, 480), (448, 288))
    native = [
        np.array([[100.0, 150.0], [153.0, 162.0], [195.0, 185.0]]),
        np.array([[600.0, 300.0], [548.0, 318.0], [505.0, 300.0]]),
    ]  # head, body, tail; ~97 px robots
    kps = np.stack([np.concatenate([lb.to_net(p), np.full((3, 1), 2.0)], 1) for p in native])
    mask = np.ones(2, bool)
    outputs = {
        "heatmaps": keypoint_heatmaps(kps, mask, (72, 112), 4, 4.0)[None],
        "pafs": paf_targets(kps, mask, (72, 112), 4, 4.0)[None],
    }
    variables = jax.jit(make_tab(big).init)(jax.random.key(0), np.zeros((1, 288, 448, 3), np.float32))
    got = sorted(
        (r["keypoints"][:, :2] for r in Predictor(big, variables).parse(outputs, 0, lb)), key=lambda p: p[0, 0]
    )
    assert len(got) == 2 and all(np.abs(g - w).max() < 1.0 for g, w in zip(got, native))


def test_distill_loss_is_the_weighted_error_to_the_teachers_maps():
    from fishjax.tab.loss import LossConfig, distill_loss

    rng = np.random.default_rng(0)
    t = {
        "heatmaps": rng.uniform(0, 1, (2, 4, 5, 3)).astype(np.float32),
        "pafs": rng.normal(size=(2, 4, 5, 4)).astype(np.float32),
    }
    cfg = LossConfig(w_heatmap=5.0, w_heatmap_peak=4.0, w_paf=1.0, w_distill=0.5)
    loss, parts = distill_loss(t["heatmaps"], t["pafs"], t, cfg)
    assert float(loss) == 0.0
    hm, paf = t["heatmaps"] + 0.1, t["pafs"] - 0.2
    loss, parts = distill_loss(hm, paf, t, cfg)
    want_hm = np.sum((1 + 4.0 * t["heatmaps"]) * 0.01) / 2
    want_paf = np.sum(np.full(paf.shape, 0.04)) / 2
    np.testing.assert_allclose([parts["distill_heatmap"], parts["distill_paf"]], [want_hm, want_paf], rtol=1e-5)
    np.testing.assert_allclose(float(loss), 0.5 * (5.0 * want_hm + want_paf), rtol=1e-5)


def test_contact_weight_adds_error_only_at_parts_against_another_robot():
    from dataclasses import replace

    from fishjax.ops.heatmaps import keypoint_heatmaps
    from fishjax.tab.loss import LossConfig, estimator_loss

    apart = np.array([[[10, 20, 2], [40, 20, 2], [70, 20, 2]], [[20, 60, 2], [50, 60, 2], [80, 60, 2]]], np.float32)
    touching = apart.copy()
    touching[1, 0, :2] = (55, 23)  # robot 1's head against robot 0's side
    mask = np.array([True, True])
    base = replace(LossConfig(), w_heatmap_peak=4.0)
    plus = replace(base, w_heatmap_contact=8.0, contact_px=5.0)
    stride, hw = 4, (24, 32)
    for kps, extra in ((apart, False), (touching, True)):
        hm = np.zeros((1, *hw, 3), np.float32)  # a network that sees nothing
        paf = np.zeros((1, *hw, 4), np.float32)
        l0 = float(estimator_loss(hm, paf, kps[None], mask[None], stride, base)[1]["heatmap"])
        l1 = float(estimator_loss(hm, paf, kps[None], mask[None], stride, plus)[1]["heatmap"])
        if not extra:
            assert l1 == l0  # nothing near another robot: the loss is stage 4's
        else:  # the extra term is 8 x target x error at that one head: sum of t^3 for its Gaussian
            t = keypoint_heatmaps(kps[1:2, :1], mask[:1], hw, stride, base.heatmap_sigma_px)
            np.testing.assert_allclose(l1 - l0, 8.0 * float(np.sum(t**3)), rtol=1e-4)
