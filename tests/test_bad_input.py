"""Bad input and interruptions, command by command: each test builds the bad input, and checks the
message, the exit code and that nothing is lost (no Python traceback anywhere).  A tiny random TAB
and a few synthetic frames: plumbing, not quality."""

from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import cv2
import numpy as np
import pytest
from test_tab_train import TINY  # the tiny TAB's --set overrides (tests/ is on sys.path under pytest)

from fishjax.cli import main

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def data(tmp_path_factory):
    """A synthetic dataset: 4 training stills, 3 test stills, a 6-frame 3-robot video (~5 s)."""
    root = tmp_path_factory.mktemp("bad_input_data")
    args = ["synth", "--out", root, "--seed", 3, "--train-images", 4, "--test-images", 3]
    args += ["--train-frames", 0, "--test-frames", 6, "--robots", 3, "--workers", 1, "--quiet"]
    assert main([str(a) for a in args]) == 0
    return root


@pytest.fixture(scope="module")
def tiny_tab(tmp_path_factory):
    from types import SimpleNamespace

    import jax

    from fishjax.models.tab import TABConfig, make_tab
    from fishjax.tab.weights import export_weights

    cfg = TABConfig(backbone="tiny", detector_features=(16, 16, 16), estimator_features=(16, 16, 16))
    v = jax.jit(make_tab(cfg).init)(jax.random.key(0), np.zeros((1, 288, 416, 3), np.float32))
    path = tmp_path_factory.mktemp("bad_input_tab") / "tiny.msgpack"
    export_weights(SimpleNamespace(params=v["params"], batch_stats=v.get("batch_stats", {})), cfg, path)
    return path


def _cli(capsys, *args) -> tuple[int, str, str]:
    """`fishjax ARGS` in this process: (exit code, stdout, stderr); never a traceback on stderr."""
    capsys.readouterr()
    try:
        code = main([str(a) for a in args])
    except SystemExit as e:  # argparse refusing an argument
        code = e.code
    out, err = capsys.readouterr()
    assert "Traceback" not in err and "Traceback" not in out
    return code, out, err


def _copy(data, tmp_path) -> Path:
    dst = tmp_path / "ds"
    shutil.copytree(data, dst)
    return dst


def _messy_folder(data, tmp_path) -> Path:
    """3 readable stills, a .jpg that is no image, a text file and a sub-folder."""
    folder = tmp_path / "messy"
    shutil.copytree(data / "testing" / "testImages", folder)
    (folder / "bad.jpg").write_bytes(b"not a jpeg at all")
    (folder / "notes.txt").write_text("hello")
    (folder / "sub").mkdir()
    return folder


# ---------------------------------------------------------------------------------------------
# check and train: an image of another size, a split that cannot be used
# ---------------------------------------------------------------------------------------------
def test_check_lists_an_image_of_another_size_and_reports_every_split(data, tmp_path, capsys):
    ds = _copy(data, tmp_path)
    cv2.imwrite(str(ds / "training" / "trainImages" / "000002.jpg"), np.full((360, 640, 3), 120, np.uint8))
    (ds / "testing" / "testVideos.json").write_text("{not json")
    code, out, err = _cli(capsys, "check", ds)
    # the image is listed, the broken split is named, and the splits after it are still reported
    assert "trainImages: loaded 3 images; 1 image skipped (1 wrong size)" in out
    assert "skipped image id=2 (file_name='000002.jpg'): wrong size: the file is 640x360, the json says 752x480" in out
    assert "testVideos: cannot be used:" in out and "invalid JSON" in out
    assert "testImages: loaded 3 images; nothing skipped" in out
    assert code == 1 and "no usable image in testVideos" in err  # a script sees it
    (ds / "testing" / "testVideos.json").unlink()
    code, out, _ = _cli(capsys, "check", ds, "--json")
    report = json.loads(out)
    assert code == 0 and report["trainImages"]["skipped_images"] == 1 and report["trainImages"]["images"] == 3


def test_check_exits_1_when_a_whole_split_is_skipped(data, tmp_path, capsys):
    ds = _copy(data, tmp_path)
    for p in (ds / "testing" / "testImages").iterdir():
        p.unlink()
    code, out, err = _cli(capsys, "check", ds)
    assert "testImages: loaded 0 images; 3 images skipped (3 missing image)" in out
    assert code == 1 and "no usable image in testImages" in err


def test_refused_training_data_leaves_no_workdir(data, tmp_path, capsys):
    ds = _copy(data, tmp_path)
    (ds / "training" / "trainImages.json").write_text("{not json")
    work = tmp_path / "run"
    code, _, err = _cli(
        capsys,
        "train",
        "tab",
        "--config",
        ROOT / "experiments/tab/tiny_smoke.py",
        "--workdir",
        work,
        "--set",
        f"data='{ds}'",
    )
    assert code == 2 and "trainImages.json: file: invalid JSON" in err
    assert not work.exists()


@pytest.mark.slow  # trains 3 steps, then resumes (two compiles of the tiny model)
def test_training_lists_an_image_of_another_size_and_trains_on(data, tmp_path, capsys):
    ds = _copy(data, tmp_path)
    cv2.imwrite(str(ds / "training" / "trainImages" / "000002.jpg"), np.full((360, 640, 3), 120, np.uint8))
    work = tmp_path / "run"
    args = ["train", "tab", "--config", ROOT / "experiments/tab/tiny_smoke.py", "--workdir", work, "--quiet"]
    args += ["--set", f"data='{ds}'", "steps=3", *TINY]
    code, out, err = _cli(capsys, *args)
    assert code == 0 and "step 3:" in out
    # said before step 0, with the name and the reason; all of it in the log
    assert "training on 3 images; 1 image skipped (1 wrong size)" in err and "000002.jpg" in err
    log = [json.loads(line) for line in (work / "log.jsonl").read_text().splitlines()]
    start = log[0]
    assert start["kind"] == "start" and start["train_images"] == 3 and start["skipped"] == 1
    assert start["skipped_images"] == [
        ["image id=2 (file_name='000002.jpg')", "wrong size: the file is 640x360, the json says 752x480"]
    ]
    # killed after step 3 was logged, before its checkpoint: the rerun repeats step 3, and logs it once
    shutil.rmtree(work / "checkpoints" / "3")
    code, _, _ = _cli(capsys, *args)
    log = [json.loads(line) for line in (work / "log.jsonl").read_text().splitlines()]
    assert code == 0
    assert [r["step"] for r in log if r["kind"] == "train"] == [1, 2, 3]
    assert [r["step"] for r in log if r["kind"] == "start"] == [0, 2] and log[-2]["dropped_records"] == 1


def test_run_log_drops_the_records_a_resumed_run_repeats(tmp_path):
    from fishjax.training.metrics import RunLog

    log = RunLog(tmp_path)
    log.write(kind="start", step=0)
    for step in range(1, 6):
        log.write(kind="train", step=step, loss=1.0 / step)
    log.write(kind="eval", step=4, AP=0.1)
    assert log.drop_after(2) == 4
    assert [(r["kind"], r["step"]) for r in log.records()] == [("start", 0), ("train", 1), ("train", 2)]
    assert log.drop_after(2) == 0


# ---------------------------------------------------------------------------------------------
# predict: the output path, stdout, what counts as an image, labels it does not need
# ---------------------------------------------------------------------------------------------
def test_predict_creates_the_output_folder_and_refuses_an_unwritable_path_first(data, tiny_tab, tmp_path, capsys):
    src = data / "testing" / "testImages"
    out = tmp_path / "missing" / "dir" / "p.json"
    code, stdout, _ = _cli(capsys, "predict", src, "--out", out, "--checkpoint", tiny_tab, "--quiet")
    assert code == 0 and isinstance(json.loads(out.read_text()), list) and f"-> {out}" in stdout
    (tmp_path / "afile").write_text("")
    t0 = time.perf_counter()
    code, _, err = _cli(capsys, "predict", src, "--out", tmp_path / "afile" / "p.json", "--checkpoint", tiny_tab)
    assert code == 2 and f"cannot create its folder {tmp_path / 'afile'}: a file is in the way" in err
    assert time.perf_counter() - t0 < 5  # refused before the weights are even loaded


def test_predict_to_stdout(data, tiny_tab, tmp_path, capsys, monkeypatch):
    monkeypatch.chdir(tmp_path)
    code, out, err = _cli(
        capsys, "predict", data / "testing" / "testImages", "--out", "-", "--checkpoint", tiny_tab, "--quiet"
    )
    assert code == 0 and isinstance(json.loads(out), list)  # stdout holds the results only
    assert "robots in 3 images -> stdout" in err and not (tmp_path / "-").exists()


def test_a_folder_counts_images_only_the_same_in_predict_and_track(data, tiny_tab, tmp_path, capsys):
    from fishjax.data.inputs import folder_images
    from fishjax.tab.predict import Predictor
    from fishjax.track.sources import open_source

    folder = _messy_folder(data, tmp_path)
    code, out, err = _cli(capsys, "predict", folder, "--out", tmp_path / "p.json", "--checkpoint", tiny_tab, "--quiet")
    assert code == 0
    assert "robots in 3 images" in out and "(1 image skipped (1 unreadable JPEG); 2 other files (not images))" in out
    assert "skipping" in err and "bad.jpg" in err and "notes.txt" in err  # what was skipped, and why
    code, out, err = _cli(
        capsys,
        "track",
        folder,
        "--out",
        tmp_path / "t.csv",
        "--checkpoint",
        tiny_tab,
        "--iol",
        "kalman",
        "--quiet",
        "--json",
    )
    summary = json.loads(out)
    assert code == 0 and summary["frames"] == 3 and summary["skipped"] == 1 and summary["other_files"] == 2
    # one shared counter: the library calls agree too
    predictor = Predictor.from_file(tiny_tab)
    with pytest.warns(UserWarning):
        predictor.predict_folder(folder, progress=False)
    src = open_source(str(folder))
    with pytest.warns(UserWarning):
        assert len(list(src)) == 3
    assert predictor.skips.counts() == src.skips.counts()
    assert folder_images(folder)[1].counts()["other_files"] == 2


def _broken_labels(data, tmp_path) -> Path:
    """testImages.json (3 stills) with every annotation broken and the images kept."""
    d = json.loads((data / "testing" / "testImages.json").read_text())
    for a in d["annotations"]:
        a["keypoints"] = a["keypoints"][:6]
    path = tmp_path / "testImages.json"
    path.write_text(json.dumps(d))
    (tmp_path / "testImages").symlink_to(data / "testing" / "testImages", target_is_directory=True)
    return path


def test_predict_and_track_need_no_labels(data, tiny_tab, tmp_path, capsys):
    path = _broken_labels(data, tmp_path)
    code, out, err = _cli(capsys, "predict", path, "--out", tmp_path / "p.json", "--checkpoint", tiny_tab, "--quiet")
    assert code == 0 and "robots in 3 images" in out and "nothing skipped" in out
    from fishjax.data import load_coco

    # ... while the labels' problems are still those of check, eval and train
    assert load_coco(path, on_error="skip").summary() == "loaded 0 images; 3 images skipped (3 bad keypoints)"


def test_a_duplicate_image_id_is_one_count_per_kind(data, tiny_tab, tmp_path, capsys):
    d = json.loads((data / "testing" / "testImages.json").read_text())
    d["images"].append(dict(d["images"][0]))  # the same id twice: neither record can be trusted
    path = tmp_path / "testImages.json"
    path.write_text(json.dumps(d))
    (tmp_path / "testImages").symlink_to(data / "testing" / "testImages", target_is_directory=True)
    code, out, _ = _cli(capsys, "predict", path, "--out", tmp_path / "p.json", "--checkpoint", tiny_tab, "--quiet")
    assert code == 0 and "robots in 2 images" in out and "(2 images skipped (2 duplicate image id))" in out
    from fishjax.data import load_coco

    coco = load_coco(path, on_error="skip")
    assert coco.summary() == "loaded 2 images; 2 images skipped (2 duplicate image id)"


# ---------------------------------------------------------------------------------------------
# track: a wrong IOL file, Ctrl-C, counts that agree with the rows
# ---------------------------------------------------------------------------------------------
def test_a_wrong_iol_file_is_refused_by_name(data, tiny_tab, tmp_path, capsys):
    video = data / "testing" / "testVideos.json"
    for wrong, why in ((tiny_tab, "it holds TAB weights"), (video, "ExtraData")):
        code, _, err = _cli(
            capsys, "track", video, "--out", tmp_path / "t.csv", "--checkpoint", tiny_tab, "--iol", wrong
        )
        assert code == 2 and f"{wrong}: not a fishjax IOL weights file" in err and why in err, err
    formation = ROOT / "fishjax" / "weights" / "formation_policy.msgpack"
    code, _, err = _cli(
        capsys, "track", video, "--out", tmp_path / "t.csv", "--checkpoint", tiny_tab, "--iol", formation
    )
    assert code == 2 and "not a fishjax IOL weights file for model 'iol'" in err


def test_ctrl_c_during_start_up_is_one_line(data, tiny_tab, tmp_path):
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    video = data / "testing" / "testVideos.json"
    cmd = [sys.executable, "-m", "fishjax", "track", str(video), "--out", str(tmp_path / "t.csv")]
    p = subprocess.Popen(
        [*cmd, "--checkpoint", str(tiny_tab), "--quiet"],
        env=env,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    time.sleep(1.0)  # importing JAX, loading the weights
    p.send_signal(signal.SIGINT)
    out, err = p.communicate(timeout=120)
    assert "Traceback" not in err, err
    if p.returncode == 130:
        assert err.strip().splitlines()[-1] == "fishjax track: stopped (Ctrl-C)"
    else:  # the machine was fast enough to be tracking already: the frames are written
        assert p.returncode == 0 and "stopped (Ctrl-C) after" in err and (tmp_path / "t.summary.json").is_file()


def test_ctrl_c_after_the_last_frame_still_writes_everything(data, tiny_tab, tmp_path, capsys, monkeypatch):
    import fishjax.track.pipeline as pipeline

    medians = pipeline.stage_medians

    def interrupted_medians(per_frame):  # Ctrl-C while the summary is being put together
        os.kill(os.getpid(), signal.SIGINT)
        return medians(per_frame)

    monkeypatch.setattr(pipeline, "stage_medians", interrupted_medians)
    video = data / "testing" / "testVideos.json"
    out = tmp_path / "t.csv"
    code, _, err = _cli(capsys, "track", video, "--out", out, "--checkpoint", tiny_tab, "--iol", "kalman", "--quiet")
    summary = json.loads((tmp_path / "t.summary.json").read_text())
    assert code == 0 and "stopped (Ctrl-C) after 6 frames" in err
    assert summary["frames"] == 6 and summary["interrupted"] and len(summary["paths"]) == 6
    # ... and once the files are written (printing the summary): one line, exit 130
    monkeypatch.setattr(pipeline, "stage_medians", medians)

    def interrupted_format(*a):
        raise KeyboardInterrupt

    monkeypatch.setattr(pipeline, "format_summary", interrupted_format)
    code, _, err = _cli(capsys, "track", video, "--out", out, "--checkpoint", tiny_tab, "--iol", "kalman", "--quiet")
    assert code == 130 and err.strip().splitlines()[-1] == "fishjax track: stopped (Ctrl-C)"
    assert json.loads((tmp_path / "t.summary.json").read_text())["frames"] == 6


def test_ctrl_c_inside_a_frame_gives_counts_that_agree_with_the_rows(data, tmp_path):
    from fishjax.data import load_coco
    from fishjax.iol.predictor import KalmanPredictor
    from fishjax.track.detector import LabelDetector
    from fishjax.track.pipeline import TrackingInterrupted, track_source
    from fishjax.track.tracker import FusedIOL, Tracker, TrackerConfig

    class StopInsideFrame(Tracker):
        def step(self, image, index=None, file_name=""):
            res = super().step(image, index, file_name)  # the state has moved on ...
            if self.frames == 5:
                raise KeyboardInterrupt  # ... and the frame is never written
            return res

    video = data / "testing" / "testVideos.json"
    tracker = StopInsideFrame(
        LabelDetector(load_coco(video)), FusedIOL(KalmanPredictor()), TrackerConfig(robots=3, full_every=0)
    )
    out = tmp_path / "t.csv"
    with pytest.raises(TrackingInterrupted) as stop:
        track_source(video, out, tracker, progress=False)
    s = stop.value.summary
    paths = [p for _, p in s["paths"]]
    assert "roi" in paths  # the premise: ROI frames were tracked
    assert s["frames"] == len(paths) == 4 and s["full_frames"] == paths.count("full")
    assert s["roi_frames"] == paths.count("roi") and s["roi_share"] == pytest.approx(paths.count("roi") / 4)
    rows = out.read_text().splitlines()[1:]
    assert len({r.split(",")[0] for r in rows}) == 4 and s["rows"] == len(rows)


# ---------------------------------------------------------------------------------------------
# frames where no robot can be seen; predictions named by file
# ---------------------------------------------------------------------------------------------
def test_grey_and_blank_frames_are_warned_about_and_counted(data, tiny_tab, tmp_path, capsys):
    folder = tmp_path / "grey"
    folder.mkdir()
    frame = cv2.imread(str(data / "testing" / "testImages" / "000001.jpg"))
    grey = cv2.cvtColor(cv2.cvtColor(frame, cv2.COLOR_BGR2GRAY), cv2.COLOR_GRAY2BGR)
    cv2.imwrite(str(folder / "a_grey.jpg"), grey)
    cv2.imwrite(str(folder / "b_blank.jpg"), np.full_like(frame, 7))
    code, out, err = _cli(capsys, "predict", folder, "--out", tmp_path / "p.json", "--checkpoint", tiny_tab, "--quiet")
    assert code == 0 and "no colour (grayscale)" in err and "nearly blank" in err
    assert "2 of the 2 images without any robot" in out
    code, out, err = _cli(
        capsys, "track", folder, "--out", tmp_path / "t.csv", "--checkpoint", tiny_tab, "--iol", "kalman", "--quiet"
    )
    assert code == 0 and "no colour (grayscale)" in err and "nearly blank" in err
    assert "2 of the 2 frames without any robot seen (2 without colour, or blank)" in out
    summary = json.loads((tmp_path / "t.summary.json").read_text())
    assert summary["frames_without_robots"] == 2 and summary["colourless_frames"] == 2


def test_the_synthetic_frames_are_not_taken_for_grey_or_blank(data):
    from fishjax.data.inputs import colour_problem

    for p in sorted((data / "testing" / "testVideos").iterdir()):
        assert colour_problem(cv2.imread(str(p))) is None, p


def test_eval_pose_matches_folder_predictions_by_file_name(data, tmp_path, capsys):
    from fishjax.data import load_coco

    gt = data / "testing" / "testImages.json"
    preds = [  # what `fishjax predict testImages/` writes for perfect robots: ids are file stems
        {"image_id": Path(s.file_name).stem, "category_id": 1, "keypoints": k.reshape(-1).tolist(), "score": 0.9}
        for s in load_coco(gt)
        for k in s.keypoints
    ]
    assert all(isinstance(s.image_id, int) for s in load_coco(gt))  # the premise: numeric ids in the json
    (tmp_path / "p.json").write_text(json.dumps(preds))
    code, out, _ = _cli(capsys, "eval", "pose", "--gt", gt, "--pred", tmp_path / "p.json", "--json")
    r = json.loads(out)
    assert code == 0 and r["AP"] == pytest.approx(1.0) and r["matched_by"] == "file_name"
    preds[0]["image_id"] = "nope"
    (tmp_path / "p.json").write_text(json.dumps(preds))
    code, _, err = _cli(capsys, "eval", "pose", "--gt", gt, "--pred", tmp_path / "p.json")
    assert code == 2 and "image_id 'nope' is not in the GT file" in err


# ---------------------------------------------------------------------------------------------
# arguments
# ---------------------------------------------------------------------------------------------
def test_bad_arguments_are_named_in_words(data, tiny_tab, tmp_path, capsys):
    video = data / "testing" / "testVideos.json"
    code, _, err = _cli(capsys, "predict", video, "--out", tmp_path / "p.json", "--robot-length", "abc")
    assert code == 2 and "expected a length in px (a number > 0) or 'auto', got 'abc'" in err
    assert "robot_length_arg" not in err
    for flag, value, want in (
        ("--full-every", -1, "must be an integer >= 0, got -1"),
        ("--max-frames", 0, "must be an integer >= 1, got 0"),
        ("--crop", 50, "must be a multiple of 32, got 50"),
        ("--robots", "two", "expected an integer >= 1, got 'two'"),
    ):
        code, _, err = _cli(capsys, "track", video, "--out", tmp_path / "t.csv", flag, value)
        assert code == 2 and want in err, (flag, err)


def test_a_source_with_no_frame_tracked_prints_no_nan(tmp_path, tiny_tab, capsys):
    folder = tmp_path / "junk"
    folder.mkdir()
    (folder / "a.jpg").write_bytes(b"junk")
    code, out, err = _cli(
        capsys, "track", folder, "--out", tmp_path / "t.csv", "--checkpoint", tiny_tab, "--iol", "kalman", "--quiet"
    )
    assert code == 0 and "0 frames tracked" in out and "nan" not in out and "no frame tracked, so no times" in out
    assert "skipped 1 frames" in out


@pytest.mark.parametrize(
    "command,wanted",
    [
        (["bench", "track"], ["frames of the synthetic video", "robots in the synthetic video"]),
        (["eval", "iol"], ["the predictors to score"]),
        (["formation", "eval"], ["random seed the starts are drawn from"]),
        (
            ["predict"],
            ["a COCO keypoint json (its labels are not read) or a folder of images", "- writes them to stdout"],
        ),
        (["track"], ["0: only when needed"]),
    ],
)
def test_every_argument_has_a_help_text(command, wanted, capsys):
    code, out, _ = _cli(capsys, *command, "-h")
    text = " ".join(out.split())  # argparse wraps the lines
    assert code == 0 and all(w in text for w in wanted), text
