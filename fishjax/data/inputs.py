"""What is an image, and how what was passed over is counted: one place for every command.

`fishjax predict`, `track`, `check` and `train` read their inputs through these, so that the same
folder or json gives the same counts and the same reasons everywhere:

    files, skips = folder_images("frames/")   # image files in natural name order; other entries in skips.others
    img = decode_image(path)                  # (H, W, 3) uint8 BGR, or the reason (a str) it cannot be had
    image_size(path)                          # (w, h) from the file's header (no decode), or None
    skips.images.append((name, reason))       # an image not used, and why
    skips.summary()                           # "1 image skipped (1 unreadable JPEG); 2 other files (not images)"
    colour_problem(img)                       # why TAB will find no robot there (grey, blank), or None

A reason reads "<kind>: <detail>" ("unreadable JPEG: truncated (no end-of-image marker)"); counts
by kind take the part before the colon.  Pure data: numpy, OpenCV only to decode.
"""

from __future__ import annotations

import os
import re
import struct
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

IMAGE_SUFFIXES = (".jpg", ".jpeg", ".png", ".bmp")  # a folder's entry is an image by its suffix
_JPEG_SUFFIXES = (".jpg", ".jpeg", ".jpe", ".jfif")


def natural_key(text: str) -> tuple:
    """Sort key under which "f2.jpg" < "f10.jpg"."""
    return tuple(int(t) if t.isdigit() else t.lower() for t in re.split(r"(\d+)", text))


def _kind_counts(items) -> Counter:
    """(name, reason) pairs -> {reason kind (the part before ":"): count}."""
    return Counter(reason.split(":", 1)[0] for _, reason in items)


def _plural(n: int, word: str) -> str:
    return f"{n} {word}" + ("" if n == 1 else "s")


@dataclass
class Skips:
    """What an input passed over, and why, by kind of thing.

    images: (name, reason) of image files or image records not used: unreadable, missing, of the
      wrong size, a duplicate id, or (for labels) an annotation that makes the image unusable.
    annotations: (name, reason) of annotations dropped on their own (their image is kept).
    others: (name, reason) of folder entries that are not images (by suffix): never counted as
      images, listed so that nothing goes unsaid.
    """

    images: list = field(default_factory=list)
    annotations: list = field(default_factory=list)
    others: list = field(default_factory=list)

    def __iadd__(self, other: Skips) -> Skips:
        self.images += other.images
        self.annotations += other.annotations
        self.others += other.others
        return self

    def counts(self) -> dict:
        """{"skipped_images": n, "image_reasons": {kind: n}, "skipped_annotations": n,
        "annotation_reasons": {kind: n}, "other_files": n}: the counts every command reports."""
        return {
            "skipped_images": len(self.images),
            "image_reasons": dict(_kind_counts(self.images).most_common()),
            "skipped_annotations": len(self.annotations),
            "annotation_reasons": dict(_kind_counts(self.annotations).most_common()),
            "other_files": len(self.others),
        }

    def summary(self) -> str:
        """E.g. "2 images skipped (1 truncated JPEG, 1 wrong size); 2 other files (not images)";
        "nothing skipped" when empty."""
        parts = []
        for items, word in ((self.images, "image"), (self.annotations, "annotation")):
            if items:
                kinds = ", ".join(f"{n} {k}" for k, n in _kind_counts(items).most_common())
                parts.append(f"{_plural(len(items), word)} skipped ({kinds})")
        if self.others:
            parts.append(f"{_plural(len(self.others), 'other file')} (not images)")
        return "; ".join(parts) or "nothing skipped"

    def lines(self, limit: int = 10) -> list[str]:
        """One "skipped image NAME: REASON" line per item, the first `limit` of each kind, then
        "... and N more"."""
        out = []
        for items, word in ((self.images, "image"), (self.annotations, "annotation"), (self.others, "file")):
            out += [f"skipped {word} {name}: {reason}" for name, reason in items[:limit]]
            if len(items) > limit:
                out.append(f"... and {len(items) - limit} more {word}s skipped")
        return out

    def as_json(self) -> dict:
        """counts() plus the items themselves ([[name, reason], ...] per kind)."""
        listed = {k: [[str(n), r] for n, r in v] for k, v in self.lists().items()}
        return {**self.counts(), "skipped": listed}

    def lists(self) -> dict:
        return {"images": self.images, "annotations": self.annotations, "others": self.others}


def is_image_name(path: Path) -> bool:
    """Whether a folder entry is taken as an image: a file with an image suffix (case aside)."""
    return path.suffix.lower() in IMAGE_SUFFIXES and path.is_file()


def folder_images(folder) -> tuple[list[Path], Skips]:
    """(the image files of `folder` in natural name order, Skips whose `others` lists every other
    entry and why it is not an image).  Raises FileNotFoundError / ValueError for a path that is no
    folder."""
    folder = Path(folder)
    if not folder.is_dir():
        raise FileNotFoundError(f"{folder}: no such folder")
    files, skips = [], Skips()
    for p in sorted(folder.iterdir(), key=lambda p: natural_key(p.name)):
        if is_image_name(p):
            files.append(p)
        elif p.is_dir():
            skips.others.append((p.name, "a folder (folders are not searched)"))
        else:
            skips.others.append(
                (p.name, f"not an image ({p.suffix or 'no suffix'}; images are {', '.join(IMAGE_SUFFIXES)})")
            )
    return files, skips


def sniff_image(path: Path) -> str | None:
    """Reason why ``path`` is not a readable image judging by its first and last bytes, else None.

    Cheap (reads ~1 KB): catches missing files, empty files, garbage bytes and truncated JPEGs
    (no end-of-image marker; libjpeg would decode those with grey rows and only a warning).
    """
    kind = "JPEG" if path.suffix.lower() in _JPEG_SUFFIXES else "image"
    try:
        size = path.stat().st_size
        with path.open("rb") as f:
            head = f.read(16)
            f.seek(max(0, size - 1024))
            tail = f.read()
    except FileNotFoundError:
        return "missing image"
    except OSError as e:
        return f"unreadable {kind}: {e.strerror or e}"
    if size == 0:
        return f"unreadable {kind}: empty file"
    if head.startswith(b"\xff\xd8\xff"):
        # Entropy-coded data stuffs every 0xFF with 0x00, so 0xFFD9 near the end is the EOI marker.
        return None if b"\xff\xd9" in tail else f"unreadable {kind}: truncated (no end-of-image marker)"
    if head.startswith(b"\x89PNG\r\n\x1a\n") or head.startswith(b"BM"):
        return None
    import cv2  # lazy: keeps `import fishjax.data` cheap

    if cv2.haveImageReader(str(path)):
        return None
    return f"unreadable {kind}: not an image file (first bytes {head[:8]!r})"


# JPEG start-of-frame markers (baseline, progressive, ...): C0-CF but C4 (DHT), C8 (JPG), CC (DAC).
_SOF = {m for m in range(0xC0, 0xD0) if m not in (0xC4, 0xC8, 0xCC)}


def image_size(path: Path) -> tuple[int, int] | None:
    """(width, height) read from a JPEG, PNG or BMP header (a few hundred bytes, no decode), or
    None for another format or a header it cannot read."""
    try:
        with Path(path).open("rb") as f:
            head = f.read(26)
            if head.startswith(b"\x89PNG\r\n\x1a\n") and head[12:16] == b"IHDR":
                return struct.unpack(">II", head[16:24])
            if head.startswith(b"BM"):
                w, h = struct.unpack("<ii", head[18:26])
                return w, abs(h)
            if head.startswith(b"\xff\xd8"):
                return _jpeg_size(f)
    except (OSError, struct.error):
        return None
    return None


def _jpeg_size(f) -> tuple[int, int] | None:
    """Walk a JPEG's marker segments from the start to its first start-of-frame (file object f)."""
    f.seek(2)
    while True:
        byte = f.read(1)
        while byte and byte != b"\xff":
            byte = f.read(1)
        while byte == b"\xff":  # fill bytes
            byte = f.read(1)
        if not byte:
            return None
        marker = byte[0]
        if marker in (0x01, 0xD8) or 0xD0 <= marker <= 0xD7:
            continue  # no length
        if marker in (0xD9, 0xDA):
            return None  # end of image, or scan data before any frame header
        (length,) = struct.unpack(">H", f.read(2))
        if marker in _SOF:
            h, w = struct.unpack(">xHH", f.read(5))
            return w, h
        f.seek(length - 2, os.SEEK_CUR)


def decode_image(path: Path) -> np.ndarray | str:
    """BGR uint8 (H, W, 3) pixels of ``path``, or the reason (a str) they cannot be had: missing,
    empty, not an image, or a truncated JPEG (which OpenCV would half-decode with only a warning)."""
    path = Path(path)
    reason = sniff_image(path)
    if reason is not None:
        return reason
    import cv2

    buf = np.fromfile(str(path), np.uint8)  # fromfile + imdecode: also works for non-ASCII paths
    img = cv2.imdecode(buf, cv2.IMREAD_COLOR) if buf.size else None
    if img is None:
        kind = "JPEG" if path.suffix.lower() in _JPEG_SUFFIXES else "image"
        return f"unreadable {kind}: OpenCV cannot decode it"
    return img


def colour_problem(img: np.ndarray) -> str | None:
    """Why TAB will likely find no robot in a decoded frame (H, W, 3) uint8, or None: the frame is
    nearly one flat value (a lens cap, an unlit camera), or has no colour (a grayscale camera or
    file: the robots are told from the water by their colour).  Looks at every 8th pixel."""
    small = np.asarray(img[::8, ::8], np.int16)
    if small.std() < 2.0:
        return "nearly blank (one flat colour)"
    spread = np.abs(small - small.mean(axis=-1, keepdims=True)).max()
    if spread <= 3:
        return "no colour (grayscale); the robots are found by their colour"
    return None


def output_path(path, flag: str = "--out") -> Path | None:
    """Where a command writes its results, checked before any work: None for "-" (stdout), else
    the path with its folder created.  Raises ValueError for a path that cannot be written."""
    if str(path) == "-":
        return None
    p = Path(path)
    if p.is_dir():
        raise ValueError(f"{flag} {path}: is a folder; give a file name")
    blocking = next((a for a in p.parents if a.exists() and not a.is_dir()), None)
    if blocking is not None:
        raise ValueError(f"{flag} {path}: cannot create its folder {blocking}: a file is in the way")
    try:
        p.parent.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise ValueError(f"{flag} {path}: cannot create its folder {p.parent} ({e.strerror or e})") from None
    if not os.access(p.parent, os.W_OK) or (p.exists() and not os.access(p, os.W_OK)):
        raise ValueError(f"{flag} {path}: cannot write there (permission denied)")
    return p
