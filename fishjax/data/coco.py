"""Loading COCO keypoint files laid out like the Robotic-Fish-Pose-Dataset.

Layout (DESIGN.md, "The real dataset's layout")::

    Dataset/training/trainImages.json + trainImages/*.jpg
    Dataset/training/trainVideos.json + trainVideos/*.jpg
    Dataset/testing/testVideos.json   + testVideos/*.jpg
    Dataset/testing/testImages.json   + testImages/*.jpg    (synthetic sets only)

Every file has one category with keypoints ["head", "body", "tail"]; each annotation carries
``keypoints = [x, y, v] * 3`` (v=0 not labelled / hidden, v=2 visible; a v=0 point may still carry
coordinates) and ``bbox = [x, y, w, h]``. Coordinates are native image pixels, integer = pixel centre.
Image ids may be strings ("00089") or ints and are kept as the file has them. Synthetic files add
``track_id`` and ``area`` per annotation and ``frame_index`` and ``video`` per image.

Pure data: numpy and OpenCV only (OpenCV is imported lazily, only to read pixels); no JAX.
"""

from __future__ import annotations

import json
import math
from collections.abc import Iterable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

import numpy as np

from fishjax.data.inputs import Skips, decode_image, image_size, natural_key
from fishjax.data.inputs import sniff_image as _sniff_image

__all__ = [
    "KEYPOINT_NAMES",
    "SPLITS",
    "DatasetError",
    "Sample",
    "CocoSet",
    "default_area",
    "load_coco",
    "read_image",
    "find_split",
    "load_split",
    "video_frames",
    "decode_image",
    "natural_key",
]

KEYPOINT_NAMES = ("head", "body", "tail")
# Split name -> sub-folder of the dataset root it lives in.
SPLITS = {
    "trainImages": "training",
    "trainVideos": "training",
    "testVideos": "testing",
    "testImages": "testing",
}
AREA_PER_LENGTH2 = 0.10  # DESIGN.md: default GT area = 0.10 * L^2 (L = head-body-tail polyline, px)
# DESIGN.md: the body point sits ~55 % of the midline from the snout; used to extrapolate L
# from a single labelled segment.
BODY_FRACTION = 0.55
_REQUIRED_KEYS = ("images", "annotations", "categories")


class DatasetError(ValueError):
    """A dataset file, or one record in it, is unusable.

    The message reads ``"<file>: <record>: <reason>"``; the three parts are also attributes so
    that callers (``on_error="skip"``, the CLI) can count and report them.
    """

    def __init__(self, file: str | Path, record: str, reason: str):
        self.file = str(file)
        self.record = record
        self.reason = reason
        super().__init__(f"{self.file}: {record}: {reason}")


# eq=False: the fields are numpy arrays, for which dataclass's generated == would be ambiguous.
@dataclass(frozen=True, eq=False)
class Sample:
    """One labelled image and its robots (n = number of annotations on it).

    Attributes:
      image_id: id as in the file (str or int).
      file_name: ``file_name`` as in the file.
      path: absolute path of the image file.
      width, height: image size from the json, pixels.
      keypoints: float32 (n, 3, 3) [x, y, v] per head/body/tail, native pixels (pixel centre = integer).
      boxes: float32 (n, 4) [x, y, w, h], native pixels.
      areas: float32 (n,) GT area in px^2 (the file's silhouette area, or 0.10 * L^2, see
        :func:`default_area`).
      track_ids: int64 (n,), -1 when the file has no ``track_id``.
      frame_index: the image's ``frame_index`` or None.
      video: the image's ``video`` or None.
      ann_ids: the annotations' ids, in the same order as the arrays.
    """

    image_id: str | int
    file_name: str
    path: Path
    width: int
    height: int
    keypoints: np.ndarray
    boxes: np.ndarray
    areas: np.ndarray
    track_ids: np.ndarray
    frame_index: int | None = None
    video: str | None = None
    ann_ids: tuple = ()

    @property
    def num_robots(self) -> int:
        return int(self.keypoints.shape[0])


@dataclass
class CocoSet:
    """A loaded COCO keypoint file.

    Attributes:
      json_path: absolute path of the json.
      image_dir: folder image file names were resolved against.
      samples: one :class:`Sample` per usable image, in the file's order.
      categories: the file's category records.
      skipped: (record, reason) of every image / annotation dropped with ``on_error="skip"``.
      skipped_images: how many of `skipped` are images dropped (the rest are annotations dropped
        on their own, their image kept or unknown): see :attr:`skips`.
    """

    json_path: Path
    image_dir: Path
    samples: list[Sample]
    categories: list[dict]
    skipped: list[tuple[str, str]] = field(default_factory=list)
    skipped_kind: list[str] = field(default_factory=list)  # "image" | "annotation", one per `skipped` entry

    def __len__(self) -> int:
        return len(self.samples)

    def __iter__(self):
        return iter(self.samples)

    def __getitem__(self, i: int) -> Sample:
        return self.samples[i]

    @property
    def num_robots(self) -> int:
        return sum(s.num_robots for s in self.samples)

    @property
    def skips(self) -> Skips:
        """`skipped` split into images and annotations (`fishjax.data.inputs.Skips`): an annotation
        that made its image unusable counts as that image skipped."""
        out = Skips()
        for item, kind in zip(self.skipped, self.skipped_kind or ["image"] * len(self.skipped)):
            (out.images if kind == "image" else out.annotations).append(item)
        return out

    def summary(self) -> str:
        """E.g. ``"loaded 798 images; 3 images skipped (2 missing image, 1 bad keypoints)"``."""
        return f"loaded {len(self.samples)} images; {self.skips.summary()}"


# ----------------------------------------------------------------------------------------------
# Small pure helpers


def default_area(keypoints: np.ndarray) -> np.ndarray:
    """GT area used when a file has none: 0.10 * L^2, L = |head-body| + |body-tail| in pixels.

    Only labelled points (v > 0) count. With one segment labelled, L is extrapolated from it using
    the body point's position (55 % of L from the snout); with fewer than two labelled points the
    length is unknown and the area is 0 (the caller then falls back to the box, see ``load_coco``).

    Args:
      keypoints: (n, 3, 3) [x, y, v], pixels.
    Returns:
      float64 (n,) areas, px^2.
    """
    kps = np.asarray(keypoints, np.float64).reshape(-1, 3, 3)
    labelled = kps[..., 2] > 0  # (n, 3)
    seg = np.linalg.norm(kps[:, 1:, :2] - kps[:, :-1, :2], axis=-1)  # (n, 2) head-body, body-tail
    seg_ok = labelled[:, 1:] & labelled[:, :-1]  # (n, 2)
    length = np.where(
        seg_ok[:, 0] & seg_ok[:, 1],
        seg[:, 0] + seg[:, 1],
        np.where(seg_ok[:, 0], seg[:, 0] / BODY_FRACTION, np.where(seg_ok[:, 1], seg[:, 1] / (1 - BODY_FRACTION), 0.0)),
    )
    # Head and tail without body: the straight line is a lower bound of the polyline, good enough.
    only_ends = ~seg_ok[:, 0] & ~seg_ok[:, 1] & labelled[:, 0] & labelled[:, 2]
    chord = np.linalg.norm(kps[:, 2, :2] - kps[:, 0, :2], axis=-1)
    length = np.where(only_ends, chord, length)
    return AREA_PER_LENGTH2 * length**2


def _is_number(x: Any) -> bool:
    return isinstance(x, (int, float)) and not isinstance(x, bool)


def _numbers(values: Any, n: int, what: str) -> np.ndarray | str:
    """``values`` as a float64 (n,) array, or the reason it is not one."""
    if not isinstance(values, (list, tuple)):
        return f"bad {what}: expected a list of {n} numbers, got {type(values).__name__}"
    if len(values) != n:
        return f"bad {what}: expected {n} numbers, got {len(values)}"
    if not all(_is_number(v) for v in values):
        return f"bad {what}: non-numeric value in {list(values)!r}"
    arr = np.asarray(values, np.float64)
    if not np.all(np.isfinite(arr)):
        return f"bad {what}: NaN or inf in {list(values)!r}"
    return arr


def _image_record(img: dict, index: int) -> str:
    if isinstance(img, dict) and "id" in img:
        return f"image id={img['id']!r} (file_name={img.get('file_name')!r})"
    return f"image #{index}"


def _ann_record(ann: dict, index: int) -> str:
    if not isinstance(ann, dict):
        return f"annotation #{index}"
    name = f"annotation id={ann['id']!r}" if "id" in ann else f"annotation #{index}"
    return f"{name} (image id={ann.get('image_id')!r})"


def _resolve_image(file_name: str, image_dir: Path, json_dir: Path) -> Path:
    """Where ``file_name`` lives: image_dir/name, else json_dir/name, else image_dir/basename.

    The fallbacks accept files whose names carry the folder ("trainImages/00089.jpg") or Windows
    separators, as labelling tools write them; the first candidate is returned if none exists.
    """
    name = file_name.replace("\\", "/")
    base = name.rsplit("/", 1)[-1]
    candidates = [image_dir / name, json_dir / name, image_dir / base]
    if Path(name).is_absolute():
        candidates.insert(0, Path(name))
    for c in candidates:
        if c.is_file():
            return c.resolve()
    return candidates[0].resolve()


# ----------------------------------------------------------------------------------------------
# Loading


def _load_json(json_path: Path) -> dict:
    if not json_path.is_file():
        what = "is a folder, not a file" if json_path.is_dir() else "missing file"
        raise DatasetError(json_path, "file", what)
    try:
        with json_path.open("r", encoding="utf-8") as f:
            data = json.load(f)
    except json.JSONDecodeError as e:
        raise DatasetError(json_path, "file", f"invalid JSON: {e.msg} at line {e.lineno} column {e.colno}") from None
    except UnicodeDecodeError as e:
        raise DatasetError(json_path, "file", f"invalid JSON: not UTF-8 text ({e.reason})") from None
    except OSError as e:
        raise DatasetError(json_path, "file", f"cannot read: {e.strerror or e}") from None
    if not isinstance(data, dict):
        raise DatasetError(json_path, "file", f"top level is a {type(data).__name__}, expected an object")
    missing = [k for k in _REQUIRED_KEYS if k not in data]
    if missing:
        raise DatasetError(json_path, "file", f"missing top-level keys {missing} (has {sorted(data)})")
    for k in _REQUIRED_KEYS:
        if not isinstance(data[k], list):
            raise DatasetError(json_path, "file", f"{k!r} is a {type(data[k]).__name__}, expected a list")
    return data


def _check_categories(json_path: Path, categories: list) -> set:
    """Ids of the (robot) categories; raises on any category that is not head/body/tail."""
    if not categories:
        raise DatasetError(json_path, "categories", "no category")
    ids = set()
    for i, cat in enumerate(categories):
        record = f"category id={cat.get('id')!r}" if isinstance(cat, dict) else f"category #{i}"
        if not isinstance(cat, dict) or "id" not in cat:
            raise DatasetError(json_path, record, "bad category: expected an object with an 'id'")
        names = cat.get("keypoints")
        if not isinstance(names, list) or len(names) != 3:
            n = len(names) if isinstance(names, list) else 0
            raise DatasetError(json_path, record, f"bad category: expected 3 keypoints {list(KEYPOINT_NAMES)}, got {n}")
        # The order is what the rest of fishjax relies on, so a different order is an error,
        # while case and whitespace are not.
        if [str(n).strip().lower() for n in names] != list(KEYPOINT_NAMES):
            raise DatasetError(
                json_path, record, f"bad category: keypoints must be {list(KEYPOINT_NAMES)}, got {names}"
            )
        ids.add(cat["id"])
    return ids


def _parse_image(img: Any, index: int, image_dir: Path, json_dir: Path, check_images: bool = True) -> dict | str:
    """Checked fields of one image record (no pixels read), or the reason it is unusable."""
    if not isinstance(img, dict):
        return f"bad image record: expected an object, got {type(img).__name__}"
    if "id" not in img:
        return "bad image record: no 'id'"
    if not isinstance(img["id"], (str, int)) or isinstance(img["id"], bool):
        return f"bad image record: id {img['id']!r} is neither a string nor an integer"
    fn = img.get("file_name")
    if not isinstance(fn, str) or not fn:
        return "bad image record: no 'file_name'"
    size = []
    for k in ("width", "height"):
        v = img.get(k)
        if v is None:
            size.append(None)  # filled from the pixels below
        elif _is_number(v) and math.isfinite(v) and v > 0 and float(v).is_integer():
            size.append(int(v))
        else:
            return f"bad image record: {k} {v!r} is not a positive integer"
    fi = img.get("frame_index")
    if fi is not None and not (_is_number(fi) and math.isfinite(fi) and float(fi).is_integer()):
        return f"bad image record: frame_index {fi!r} is not an integer"
    video = img.get("video")
    path = _resolve_image(fn, image_dir, json_dir)
    reason = _sniff_image(path) if check_images or None in size else None
    if reason is not None:
        return f"{reason}: {path}" if reason == "missing image" else reason
    if check_images and None not in size:
        found = image_size(path)
        if found is not None and tuple(found) != tuple(size):
            return f"wrong size: the file is {found[0]}x{found[1]}, the json says {size[0]}x{size[1]}"
    if None in size:
        # Some labelling tools omit the size; the pixels know it (costs a decode, only then).
        pixels = decode_image(path)
        if isinstance(pixels, str):
            return pixels
        size = [pixels.shape[1], pixels.shape[0]]
    return dict(
        image_id=img["id"],
        file_name=fn,
        path=path,
        width=size[0],
        height=size[1],
        frame_index=None if fi is None else int(fi),
        video=None if video is None else str(video),
    )


def _parse_annotation(ann: Any, cat_ids: set, area_mode: str) -> dict | str:
    """Checked arrays of one annotation, or the reason it is unusable."""
    if not isinstance(ann, dict):
        return f"bad annotation: expected an object, got {type(ann).__name__}"
    if "category_id" in ann and ann["category_id"] not in cat_ids:
        return f"unknown category: category_id {ann['category_id']!r} (categories {sorted(cat_ids, key=str)})"
    if "keypoints" not in ann:
        return "bad keypoints: no 'keypoints'"
    kps = _numbers(ann["keypoints"], 9, "keypoints")
    if isinstance(kps, str):
        return kps
    kps = kps.reshape(3, 3)
    if not np.all(np.isin(kps[:, 2], (0, 1, 2))):
        return f"bad keypoints: visibility must be 0, 1 or 2, got {kps[:, 2].tolist()}"
    if "bbox" not in ann:
        return "bad box: no 'bbox'"
    box = _numbers(ann["bbox"], 4, "box")
    if isinstance(box, str):
        return box
    if box[2] < 0 or box[3] < 0:
        return f"bad box: negative width/height in {box.tolist()}"
    area = ann.get("area")
    if area is not None and not _is_number(area):
        return f"bad area: {area!r} is not a number"
    if area is not None and not math.isfinite(area):
        return f"bad area: {area!r}"
    use_file_area = area_mode != "length" and area is not None and area > 0
    if use_file_area and area_mode == "auto" and abs(area - box[2] * box[3]) <= 0.01 * max(area, 1.0):
        # Labelling tools write the box's area; it is not a silhouette, and the OKS scale from it
        # would be 2-5x too large for a slanted robot.
        use_file_area = False
    if use_file_area:
        area = float(area)
    else:
        area = float(default_area(kps[None])[0])
        if area <= 0:
            # Fewer than two labelled points: take the box's longer side as the robot's length.
            area = AREA_PER_LENGTH2 * float(max(box[2], box[3])) ** 2
        area = max(area, 1.0)  # COCOeval divides by the area
    tid = ann.get("track_id", -1)
    if tid is None:
        tid = -1
    if not (_is_number(tid) and math.isfinite(tid) and float(tid).is_integer()):
        return f"bad annotation: track_id {tid!r} is not an integer"
    return dict(keypoints=kps, box=box, area=area, track_id=int(tid), ann_id=ann.get("id"))


def load_coco(
    json_path: str | Path,
    image_dir: str | Path | None = None,
    *,
    on_error: Literal["raise", "skip"] = "raise",
    area: Literal["auto", "file", "length"] = "auto",
    check_images: bool = True,
    labels: bool = True,
) -> CocoSet:
    """Load and validate one COCO keypoint file.

    Checks: the file exists and is JSON with ``images``, ``annotations`` and ``categories``; each
    category has keypoints head/body/tail; each image record has id and file_name and its file
    exists and looks like an image (first/last bytes; pixels are decoded only by
    :func:`read_image`, or here when the json lacks width/height); each annotation refers to a
    known image, has 9 finite keypoint numbers with v in {0, 1, 2} and a finite box with w, h >= 0.

    Args:
      json_path: e.g. ``Dataset/training/trainImages.json``.
      image_dir: folder of the images; default: the folder named like the json
        (``trainImages.json`` -> ``trainImages/``).
      on_error: "raise": the first problem raises :class:`DatasetError`. "skip": an image with any
        problem (its own record, its file or one of its annotations) is dropped, as is an
        annotation of an unknown image, and each is listed in ``CocoSet.skipped``. Problems with
        the file as a whole (missing, not JSON, bad categories) raise in both modes.
      area: "auto": the file's ``area`` when > 0 and not merely the box's w*h, else the
        0.10 * L^2 default; "file": the file's area when > 0; "length": always the default.
      check_images: False for labels only (e.g. scoring predictions against a GT json whose images
        are elsewhere): image files are not looked at, unless the json lacks an image's size.
        True: each file must exist, look like an image, and (JPEG, PNG, BMP headers) be of the size
        the json gives it, so that an image of another size is dropped here, not met mid-training.
      labels: False for images only (prediction, tracking): annotations are not read, every
        usable image record is kept with n = 0 robots, and a label problem drops nothing.
    Returns:
      a :class:`CocoSet`; images without annotations are kept (n = 0).
    Raises:
      DatasetError: naming the file, the record and the reason.
    """
    if on_error not in ("raise", "skip"):
        raise ValueError(f"on_error must be 'raise' or 'skip', got {on_error!r}")
    if area not in ("auto", "file", "length"):
        raise ValueError(f"area must be 'auto', 'file' or 'length', got {area!r}")
    json_path = Path(json_path).expanduser().resolve()
    image_dir = (json_path.parent / json_path.stem) if image_dir is None else Path(image_dir).expanduser()
    image_dir = image_dir.resolve()
    data = _load_json(json_path)
    cat_ids = _check_categories(json_path, data["categories"]) if labels else set()
    skipped: list[tuple[str, str]] = []

    kinds: list[str] = []

    def problem(record: str, reason: str, kind: str = "image") -> None:
        if on_error == "raise":
            raise DatasetError(json_path, record, reason)
        skipped.append((record, reason))
        kinds.append(kind)

    images: dict[Any, dict] = {}  # image id -> parsed record, in file order
    records: dict[Any, str] = {}  # image id -> its record's name, to list a duplicate's first record
    bad_ids: set = set()  # ids of images already dropped
    for i, img in enumerate(data["images"]):
        record = _image_record(img, i)
        parsed = _parse_image(img, i, image_dir, json_path.parent, check_images)
        iid = img.get("id") if isinstance(img, dict) else None
        if isinstance(iid, (str, int)) and (iid in images or iid in bad_ids):
            # Annotations could belong to either record, so neither is trustworthy.
            if iid in images:
                images.pop(iid)
                problem(records[iid], "duplicate image id: both records dropped")
            parsed = "duplicate image id: both records dropped"
        if isinstance(parsed, str):
            problem(record, parsed)
            if isinstance(img, dict) and "id" in img and isinstance(img["id"], (str, int)):
                bad_ids.add(img["id"])
            continue
        images[parsed["image_id"]] = parsed
        records[parsed["image_id"]] = record
    # Some converters write image ids as ints in one list and strings in the other.
    by_str = {str(k): k for k in [*images, *bad_ids]}

    per_image: dict[Any, list[dict]] = {k: [] for k in images}
    for i, ann in enumerate(data["annotations"] if labels else []):
        record = _ann_record(ann, i)
        iid = ann.get("image_id") if isinstance(ann, dict) else None
        if isinstance(iid, (str, int)) and not isinstance(iid, bool):
            iid = iid if iid in images or iid in bad_ids else by_str.get(str(iid), iid)
        else:
            iid = None  # also keeps unhashable junk out of the dict look-ups below
        if iid in bad_ids:
            continue  # its image is already dropped (and counted)
        if not isinstance(ann, dict) or "image_id" not in ann:
            problem(record, "bad annotation: no 'image_id'", "annotation")
            continue
        if iid is None or iid not in images:
            problem(record, f"unknown image: no image with id {ann['image_id']!r}", "annotation")
            continue
        parsed = _parse_annotation(ann, cat_ids, area)
        if isinstance(parsed, str):
            problem(record, parsed)
            bad_ids.add(iid)
            del images[iid], per_image[iid]
            continue
        per_image[iid].append(parsed)

    samples = []
    for iid, img in images.items():
        anns = per_image[iid]
        n = len(anns)
        samples.append(
            Sample(
                keypoints=np.array([a["keypoints"] for a in anns], np.float32).reshape(n, 3, 3),
                boxes=np.array([a["box"] for a in anns], np.float32).reshape(n, 4),
                areas=np.array([a["area"] for a in anns], np.float32).reshape(n),
                track_ids=np.array([a["track_id"] for a in anns], np.int64).reshape(n),
                ann_ids=tuple(a["ann_id"] for a in anns),
                **img,
            )
        )
    return CocoSet(
        json_path=json_path,
        image_dir=image_dir,
        samples=samples,
        categories=list(data["categories"]),
        skipped=skipped,
        skipped_kind=kinds,
    )


def read_image(sample: Sample) -> np.ndarray:
    """The sample's pixels as uint8 (H, W, 3) BGR.

    Raises:
      DatasetError: (file, image id, "missing image" | "unreadable JPEG: ..." |
        "size WxH does not match the json's WxH").
    """
    record = f"image id={sample.image_id!r}"
    img = decode_image(Path(sample.path))
    if isinstance(img, str):
        raise DatasetError(sample.path, record, img)
    h, w = img.shape[:2]
    if (w, h) != (sample.width, sample.height):
        raise DatasetError(
            sample.path, record, f"size {w}x{h} does not match the json's {sample.width}x{sample.height}"
        )
    return img


# ----------------------------------------------------------------------------------------------
# Dataset layout


def _dataset_candidates(root: Path) -> list[Path]:
    """Folders that may hold training/ and testing/: root itself, root/Dataset, root's parent
    (when root is training/ or testing/)."""
    out = [root, root / "Dataset"]
    if root.name in ("training", "testing"):
        out.append(root.parent)
    return out


def find_split(root: str | Path, name: str) -> Path:
    """Path of split ``name``'s json under a dataset root.

    Args:
      root: the folder holding training/ and testing/ (i.e. ``Dataset/``), or its parent, or
        one of training/ / testing/.
      name: one of "trainImages", "trainVideos", "testVideos", "testImages".
    Returns:
      e.g. ``root/training/trainImages.json`` (absolute).
    Raises:
      DatasetError: naming what was looked for and the json files that do exist.
    """
    root = Path(root).expanduser().resolve()
    if name not in SPLITS:
        raise DatasetError(root, f"split {name!r}", f"unknown split; expected one of {list(SPLITS)}")
    tried = []
    for base in _dataset_candidates(root):
        p = base / SPLITS[name] / f"{name}.json"
        tried.append(p)
        if p.is_file():
            return p
    found = (
        sorted(
            {
                str(p.relative_to(root))
                for base in _dataset_candidates(root)
                if base.is_dir()
                for p in base.glob("*/*.json")
            }
            | {str(p.relative_to(root)) for p in root.glob("*.json")}
        )
        if root.is_dir()
        else []
    )
    where = "folder does not exist" if not root.is_dir() else f"found: {found if found else 'no json files'}"
    raise DatasetError(root, f"split {name!r}", f"not found; looked for {[str(t) for t in tried]}; {where}")


def load_split(root: str | Path, name: str, **kwargs) -> CocoSet:
    """``load_coco(find_split(root, name), **kwargs)``."""
    return load_coco(find_split(root, name), **kwargs)


def video_frames(coco_set: CocoSet | Iterable[Sample]) -> list[Sample]:
    """Samples in playback order: by (video, frame_index), falling back to natural file-name order.

    Real video splits have no ``video`` / ``frame_index``; their frames are numbered file names,
    and the natural order ("f2" < "f10") is the playback order.
    """
    samples = list(coco_set.samples if isinstance(coco_set, CocoSet) else coco_set)

    def key(s: Sample) -> tuple:
        has_fi = s.frame_index is not None
        return (s.video or "", 0 if has_fi else 1, s.frame_index if has_fi else 0, natural_key(s.file_name))

    return sorted(samples, key=key)
