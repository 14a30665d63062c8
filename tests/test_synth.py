"""`fishjax synth` end to end: the issue's acceptance checks on a small dataset."""

import hashlib
import subprocess
import sys

import numpy as np
import pytest
from pycocotools.coco import COCO

from fishjax.cli import main
from fishjax.data import load_split, read_image
from fishjax.data.check import check_split

ARGS = [
    "--seed",
    "4242",
    "--train-images",
    "6",
    "--test-images",
    "3",
    "--train-frames",
    "12",
    "--test-frames",
    "8",
    "--quiet",
]
SPLITS = {"trainImages": "training", "testImages": "testing", "trainVideos": "training", "testVideos": "testing"}


def _digest(root):
    return {n: hashlib.sha256((root / f / f"{n}.json").read_bytes()).hexdigest() for n, f in SPLITS.items()}


@pytest.fixture(scope="module")
def dataset(tmp_path_factory):
    root = tmp_path_factory.mktemp("synth")
    assert main(["synth", "--out", str(root), *ARGS]) == 0
    return root


def test_writes_the_real_layout_and_pycocotools_loads_it(dataset):
    counts = {"trainImages": 6, "testImages": 3, "trainVideos": 12, "testVideos": 8}
    for name, folder in SPLITS.items():
        coco = COCO(str(dataset / folder / f"{name}.json"))
        assert len(coco.getImgIds()) == counts[name]
        assert coco.loadCats(1)[0]["keypoints"] == ["head", "body", "tail"]
        ann = coco.loadAnns(coco.getAnnIds())[0]
        assert {"track_id", "area", "bbox", "keypoints"} <= set(ann)
        img = coco.loadImgs(coco.getImgIds()[0])[0]
        assert {"frame_index", "video"} <= set(img) and (img["width"], img["height"]) == (752, 480)
        assert (dataset / folder / name / img["file_name"]).is_file()


def test_labels_agree_with_pixels_and_scale(dataset):
    for name in SPLITS:
        report = check_split(load_split(dataset, name))
        assert report["sizes"] == [(752, 480)]
        assert report["body_on_robot_colour"] >= 0.97, report
        assert 80 <= report["median_length_px"] <= 120, report
        # TAB's rule (head->body / 0.55) agrees with the polyline on robots this straight, within 5 %
        assert abs(report["robot_length_px"] / report["median_length_px"] - 1) < 0.05, report


def test_video_identities_persist_and_move_smoothly(dataset):
    for name in ("trainVideos", "testVideos"):
        coco = load_split(dataset, name)
        report = check_split(coco)
        assert report["track_ids"] == 5  # --robots default
        assert report["track_births_after_first_frame"] == 0
        assert report["max_body_jump_px"] <= 50
        frames = [s.frame_index for s in coco.samples]
        assert frames == list(range(len(frames)))


def test_same_seed_same_files_byte_for_byte(dataset, tmp_path):
    assert main(["synth", "--out", str(tmp_path), *ARGS]) == 0
    assert _digest(tmp_path) == _digest(dataset)
    img_a = (dataset / "training" / "trainVideos" / "000005.jpg").read_bytes()
    img_b = (tmp_path / "training" / "trainVideos" / "000005.jpg").read_bytes()
    assert img_a == img_b


def test_other_seed_other_data_and_zero_skips_a_split(dataset, tmp_path):
    assert (
        main(
            [
                "synth",
                "--out",
                str(tmp_path),
                "--seed",
                "1",
                "--train-images",
                "0",
                "--test-images",
                "2",
                "--train-frames",
                "0",
                "--test-frames",
                "0",
                "--quiet",
            ]
        )
        == 0
    )
    assert not (tmp_path / "training").exists()
    a = read_image(load_split(tmp_path, "testImages").samples[0])
    b = read_image(load_split(dataset, "testImages").samples[0])
    assert np.abs(a.astype(int) - b.astype(int)).mean() > 5


def test_bad_arguments_give_a_clear_error(tmp_path, capsys):
    assert main(["synth", "--out", str(tmp_path), "--robots", "0", "--quiet"]) == 2
    assert "--robots" in capsys.readouterr().err


def test_console_script_help():
    out = subprocess.run([sys.executable, "-m", "fishjax.cli", "--help"], capture_output=True, text=True, check=True)
    assert "synth" in out.stdout
    out = subprocess.run(
        [sys.executable, "-m", "fishjax.cli", "synth", "--help"], capture_output=True, text=True, check=True
    )
    assert "--train-images" in out.stdout and "--robots" in out.stdout


def test_a_reader_that_closes_the_pipe_costs_no_traceback(dataset):
    """`fishjax check D | head -1`: stdout closed before the report is written."""
    p = subprocess.Popen(
        [sys.executable, "-m", "fishjax", "check", str(dataset)], stdout=subprocess.PIPE, stderr=subprocess.PIPE
    )
    p.stdout.close()
    err = p.stderr.read().decode()
    assert p.wait() == 141 and "Traceback" not in err, err


def test_check_reports_a_corrupt_image_and_goes_on(dataset, tmp_path, capsys):
    import shutil

    root = tmp_path / "copy"
    shutil.copytree(dataset, root)
    (root / "training" / "trainImages" / "000002.jpg").write_bytes(b"not a jpeg")
    assert main(["check", str(root)]) == 0
    out = capsys.readouterr().out
    assert "trainImages: loaded 5 images; 1 image skipped (1 unreadable JPEG)" in out
    assert "000002.jpg" in out and "unreadable" in out
    assert main(["check", str(tmp_path / "nothing")]) == 2
    assert "not found" in capsys.readouterr().err


def test_eval_pose_command_scores_ground_truth_as_perfect(dataset, tmp_path, capsys):
    import json

    coco = load_split(dataset, "testImages")
    preds = [
        {
            "image_id": s.image_id,
            "category_id": 1,
            "score": 1.0,
            "keypoints": np.concatenate([k[:, :2], np.ones((3, 1))], 1).reshape(-1).tolist(),
        }
        for s in coco.samples
        for k in s.keypoints
    ]
    (tmp_path / "p.json").write_text(json.dumps(preds))
    assert main(["eval", "pose", "--gt", str(coco.json_path), "--pred", str(tmp_path / "p.json"), "--json"]) == 0
    report = json.loads(capsys.readouterr().out)
    assert report["AP"] == pytest.approx(1.0) and report["PCK2"] == 1.0 and report["rmse_body"] == 0.0
