"""fishjax.data.coco on tiny hand-written datasets in the real dataset's layout."""

import json
import math

import cv2
import numpy as np
import pytest

from fishjax.data import CocoSet, DatasetError, Sample, default_area, find_split, load_coco, read_image, video_frames

W, H = 752, 480
CATEGORY = {
    "id": 1,
    "name": "fish",
    "supercategory": "fish",
    "keypoints": ["head", "body", "tail"],
    "skeleton": [[1, 2], [2, 3]],
}


def write_jpeg(path, seed=0):
    rng = np.random.default_rng(seed)
    img = np.full((H, W, 3), (120, 60, 10), np.uint8)  # deep blue water
    img[rng.integers(0, H, 50), rng.integers(0, W, 50)] = 255
    path.parent.mkdir(parents=True, exist_ok=True)
    assert cv2.imwrite(str(path), img)


def real_like(root, n_images=3):
    """Dataset/training/trainImages.json like the real one: string ids, no area, a v=0 point."""
    split = root / "Dataset" / "training"
    images, anns = [], []
    for i in range(n_images):
        iid = f"{89 + i:05d}"
        write_jpeg(split / "trainImages" / f"{iid}.jpg", seed=i)
        images.append({"id": iid, "file_name": f"{iid}.jpg", "width": W, "height": H})
        for r in range(2):
            x0, y0 = 100.0 + 200 * r + i, 100.0 + 50 * r
            # head -> body 30-40-50 triangle (50 px), body -> tail 50 px straight down: L = 100.
            kps = [x0, y0, 2, x0 + 30, y0 + 40, 2, x0 + 30, y0 + 90, 2]
            if r == 1 and i == 0:
                kps[8] = 0  # hidden tail that still carries coordinates
            anns.append(
                {
                    "id": len(anns) + 1,
                    "image_id": iid,
                    "category_id": 1,
                    "keypoints": kps,
                    "num_keypoints": 3,
                    "bbox": [x0 - 5, y0 - 5, 45, 105],
                    "iscrowd": 0,
                    "segmentation": [],
                }
            )
    data = {"images": images, "annotations": anns, "categories": [CATEGORY]}
    path = split / "trainImages.json"
    path.write_text(json.dumps(data))
    return path, data


def synthetic(root, n_frames=4):
    """Dataset/testing/testVideos.json as fishjax's renderer writes it: int ids, area, track_id."""
    split = root / "Dataset" / "testing"
    images, anns = [], []
    for f in reversed(range(n_frames)):  # listed out of order on purpose
        iid = 1000 + f
        name = f"clipA_{f}.jpg"
        write_jpeg(split / "testVideos" / name, seed=f)
        images.append({"id": iid, "file_name": name, "width": W, "height": H, "frame_index": f, "video": "clipA"})
        for t in range(3):
            x0 = 50.0 + 150 * t + 2 * f
            anns.append(
                {
                    "id": 10 * iid + t,
                    "image_id": iid,
                    "category_id": 1,
                    "track_id": t,
                    "area": 950.0 + t,
                    "keypoints": [x0, 200, 2, x0 + 55, 200, 2, x0 + 98, 200, 2],
                    "bbox": [x0 - 4, 190, 106, 20],
                }
            )
    data = {"images": images, "annotations": anns, "categories": [CATEGORY]}
    path = split / "testVideos.json"
    path.write_text(json.dumps(data))
    return path, data


def test_real_like_loads_and_matches_pycocotools(tmp_path):
    from pycocotools.coco import COCO

    path, data = real_like(tmp_path)
    cs = load_coco(path)
    assert isinstance(cs, CocoSet) and len(cs) == 3 and cs.skipped == []
    assert cs.summary() == "loaded 3 images; nothing skipped"
    assert cs.image_dir == path.parent / "trainImages"
    s = cs.samples[0]
    assert isinstance(s, Sample) and s.image_id == "00089" and s.file_name == "00089.jpg"
    assert s.path.is_absolute() and s.path.is_file() and (s.width, s.height) == (W, H)
    assert s.keypoints.dtype == np.float32 and s.keypoints.shape == (2, 3, 3)
    assert s.boxes.dtype == np.float32 and s.boxes.shape == (2, 4)
    assert s.track_ids.dtype == np.int64 and s.track_ids.tolist() == [-1, -1]
    assert s.frame_index is None and s.video is None and s.ann_ids == (1, 2)
    assert s.keypoints[1, 2].tolist() == [330.0, 240.0, 0.0]  # v=0 keeps its coordinates
    # No area in the file: 0.10 * L^2 with L = 50 + 50 px; with the tail hidden, L = 50 / 0.55.
    np.testing.assert_allclose(cs.samples[1].areas, [1000.0, 1000.0], rtol=1e-6)
    np.testing.assert_allclose(s.areas, [1000.0, 0.10 * (50 / 0.55) ** 2], rtol=1e-6)

    coco = COCO(str(path))
    assert sorted(coco.getImgIds()) == [x.image_id for x in cs.samples]
    for smp in cs.samples:
        anns = coco.loadAnns(coco.getAnnIds(imgIds=[smp.image_id]))
        np.testing.assert_array_equal(
            np.array([a["keypoints"] for a in anns], np.float32).reshape(-1, 3, 3), smp.keypoints
        )
        np.testing.assert_array_equal(np.array([a["bbox"] for a in anns], np.float32), smp.boxes)
    img = read_image(s)
    assert img.dtype == np.uint8 and img.shape == (H, W, 3)


def test_synthetic_fields_and_video_order(tmp_path):
    path, _ = synthetic(tmp_path)
    cs = load_coco(path)
    assert [s.image_id for s in cs.samples] == [1003, 1002, 1001, 1000]  # file order kept
    s = cs.samples[0]
    assert s.track_ids.tolist() == [0, 1, 2] and s.areas.tolist() == [950.0, 951.0, 952.0]
    assert s.video == "clipA" and s.frame_index == 3
    assert [s.frame_index for s in video_frames(cs)] == [0, 1, 2, 3]


def test_video_frames_falls_back_to_natural_file_order(tmp_path):
    s = [
        Sample(
            image_id=i,
            file_name=n,
            path=tmp_path / n,
            width=W,
            height=H,
            keypoints=np.zeros((0, 3, 3)),
            boxes=np.zeros((0, 4)),
            areas=np.zeros(0),
            track_ids=np.zeros(0, np.int64),
        )
        for i, n in enumerate(["f10.jpg", "f2.jpg", "f1.jpg"])
    ]
    assert [x.file_name for x in video_frames(s)] == ["f1.jpg", "f2.jpg", "f10.jpg"]


def test_default_area_formula():
    kps = np.array(
        [
            [[0, 0, 2], [30, 40, 2], [30, 90, 2]],  # L = 50 + 50
            [[0, 0, 2], [0, 55, 2], [0, 0, 0]],  # only head-body: L = 55 / 0.55
            [[0, 0, 0], [0, 0, 0], [0, 0, 0]],
        ],
        np.float32,
    )
    np.testing.assert_allclose(default_area(kps), [1000.0, 1000.0, 0.0], rtol=1e-9)


def test_area_equal_to_box_area_is_ignored(tmp_path):
    path, data = real_like(tmp_path, n_images=1)
    data["annotations"][0]["area"] = 45 * 105  # what labelling tools write: the box's area
    data["annotations"][1]["area"] = 0  # meaningless
    path.write_text(json.dumps(data))
    np.testing.assert_allclose(load_coco(path).samples[0].areas[:1], [1000.0], rtol=1e-6)
    assert load_coco(path, area="file").samples[0].areas[0] == 45 * 105


def test_string_and_int_ids_are_matched(tmp_path):
    path, data = synthetic(tmp_path, n_frames=1)
    for a in data["annotations"]:
        a["image_id"] = str(a["image_id"])
    path.write_text(json.dumps(data))
    assert load_coco(path).samples[0].num_robots == 3


# Each case: (mutate(data, json_path), record substring, reason substring).
def _missing_image(data, path):
    (path.parent / "trainImages" / "00090.jpg").unlink()


def _short_keypoints(data, path):
    data["annotations"][2]["keypoints"] = data["annotations"][2]["keypoints"][:6]


def _nan_keypoint(data, path):
    data["annotations"][2]["keypoints"][4] = float("nan")


def _negative_box(data, path):
    data["annotations"][2]["bbox"][2] = -3


def _garbage_jpeg(data, path):
    (path.parent / "trainImages" / "00090.jpg").write_bytes(b"this is not a jpeg" * 100)


def _truncated_jpeg(data, path):
    p = path.parent / "trainImages" / "00090.jpg"
    p.write_bytes(p.read_bytes()[: p.stat().st_size // 2])


def _unknown_image(data, path):
    data["annotations"][2]["image_id"] = "99999"


BAD = [
    (_missing_image, "image id='00090'", "missing image"),
    (_short_keypoints, "annotation id=3", "bad keypoints: expected 9 numbers, got 6"),
    (_nan_keypoint, "annotation id=3", "bad keypoints: NaN or inf"),
    (_negative_box, "annotation id=3", "bad box: negative width/height"),
    (_garbage_jpeg, "image id='00090'", "unreadable JPEG"),
    (_truncated_jpeg, "image id='00090'", "unreadable JPEG"),
    (_unknown_image, "annotation id=3", "unknown image"),
]


@pytest.mark.parametrize("mutate,record,reason", BAD, ids=[b[0].__name__ for b in BAD])
def test_bad_input_raises_then_skips(tmp_path, mutate, record, reason):
    path, data = real_like(tmp_path)
    mutate(data, path)
    path.write_text(json.dumps(data))  # json.dumps writes NaN as NaN, as a careless tool would
    with pytest.raises(DatasetError) as e:
        load_coco(path)
    msg = str(e.value)
    assert str(path) in msg and record in msg and reason in msg, msg
    assert e.value.file == str(path) and record in e.value.record and reason in e.value.reason

    cs = load_coco(path, on_error="skip")
    assert len(cs.skipped) == 1 and record in cs.skipped[0][0] and reason in cs.skipped[0][1]
    kind = reason.split(":")[0]
    what = "annotation" if mutate is _unknown_image else "image"  # one count per kind of record
    assert cs.summary().endswith(f"1 {what} skipped (1 {kind})")
    if mutate is _unknown_image:
        # The annotation is dropped; its (wrong) image is unknown, so every image stays.
        assert len(cs) == 3 and cs.samples[1].num_robots == 1
    else:
        assert [s.image_id for s in cs.samples] == ["00089", "00091"]  # the whole image is dropped


def test_skip_counts_several_problems(tmp_path):
    path, data = real_like(tmp_path, n_images=5)
    _missing_image(data, path)
    (path.parent / "trainImages" / "00091.jpg").unlink()
    data["annotations"][6]["keypoints"] = [1, 2, 3]  # image 00092
    path.write_text(json.dumps(data))
    cs = load_coco(path, on_error="skip")
    assert [s.image_id for s in cs.samples] == ["00089", "00093"]
    assert cs.summary() == "loaded 2 images; 3 images skipped (2 missing image, 1 bad keypoints)"


@pytest.mark.parametrize(
    "content,reason",
    [
        ("{not json", "invalid JSON"),
        ('{"images": [], "annotations": []}', "missing top-level keys ['categories']"),
        ("[1, 2]", "top level is a list"),
    ],
)
def test_bad_file_raises_in_both_modes(tmp_path, content, reason):
    path = tmp_path / "testVideos.json"
    path.write_text(content)
    for mode in ("raise", "skip"):
        with pytest.raises(DatasetError, match="file: " + reason.replace("[", r"\[").replace("]", r"\]")) as e:
            load_coco(path, on_error=mode)
        assert str(path) in str(e.value)


def test_missing_file_and_bad_category(tmp_path):
    with pytest.raises(DatasetError, match="missing file"):
        load_coco(tmp_path / "nope.json")
    path, data = real_like(tmp_path, n_images=1)
    data["categories"] = [dict(CATEGORY, keypoints=["head", "tail"])]
    path.write_text(json.dumps(data))
    with pytest.raises(DatasetError, match=r"category id=1: bad category: expected 3 keypoints"):
        load_coco(path, on_error="skip")


def test_read_image_errors(tmp_path):
    path, _ = real_like(tmp_path, n_images=1)
    s = load_coco(path).samples[0]
    jpeg = s.path.read_bytes()
    s.path.write_bytes(b"\x00garbage" * 50)
    with pytest.raises(DatasetError, match=r"image id='00089': unreadable JPEG") as e:
        read_image(s)
    assert str(s.path) in str(e.value)
    s.path.write_bytes(jpeg[:-2000])  # truncated: libjpeg would hand back grey rows
    with pytest.raises(DatasetError, match="unreadable JPEG"):
        read_image(s)
    cv2.imwrite(str(s.path), np.zeros((240, 376, 3), np.uint8))
    with pytest.raises(DatasetError, match="size 376x240 does not match the json's 752x480"):
        read_image(s)
    s.path.unlink()
    with pytest.raises(DatasetError, match="missing image"):
        read_image(s)


def test_find_split(tmp_path):
    path, _ = real_like(tmp_path, n_images=1)
    ds = tmp_path / "Dataset"
    assert find_split(ds, "trainImages") == path
    assert find_split(tmp_path, "trainImages") == path  # the parent of Dataset/
    assert find_split(ds / "training", "trainImages") == path
    with pytest.raises(DatasetError) as e:
        find_split(ds, "testVideos")
    assert "testVideos.json" in str(e.value) and "training/trainImages.json" in str(e.value)
    with pytest.raises(DatasetError, match="unknown split"):
        find_split(ds, "valImages")
    with pytest.raises(DatasetError, match="folder does not exist"):
        find_split(tmp_path / "absent", "trainImages")


def test_no_bare_errors_on_junk_records(tmp_path):
    path, data = real_like(tmp_path, n_images=2)
    data["images"].append("junk")
    data["annotations"].append({"id": 99, "image_id": [1], "keypoints": [0] * 9, "bbox": [0, 0, 1, 1]})
    data["annotations"][0]["keypoints"][0] = "12"
    data["annotations"][2]["area"] = math.inf
    path.write_text(json.dumps(data))
    cs = load_coco(path, on_error="skip")
    assert len(cs) == 0 and len(cs.skipped) == 4, cs.skipped
    with pytest.raises(DatasetError, match="image #2: bad image record"):
        load_coco(path)


def test_duplicate_image_id(tmp_path):
    path, data = real_like(tmp_path, n_images=2)
    data["images"].append(dict(data["images"][0]))
    path.write_text(json.dumps(data))
    with pytest.raises(DatasetError, match="image id='00089' .*duplicate image id"):
        load_coco(path)
    cs = load_coco(path, on_error="skip")
    assert [s.image_id for s in cs.samples] == ["00090"]
    # both records are images dropped, and the annotations of the id are no skip of their own
    assert cs.summary() == "loaded 1 images; 2 images skipped (2 duplicate image id)"
    assert cs.skips.counts()["skipped_images"] == 2 and cs.skips.counts()["skipped_annotations"] == 0
