"""Datasets: COCO keypoint files in the Robotic-Fish-Pose-Dataset layout, and the input pipeline.

Importing this package is cheap (numpy only): OpenCV is loaded when pixels are first read, and the
pipeline names (``make_batches``, ``letterbox``, ...) are imported from ``fishjax.data.pipeline``
on first use.
"""

from fishjax.data.coco import (
    KEYPOINT_NAMES,
    SPLITS,
    CocoSet,
    DatasetError,
    Sample,
    decode_image,
    default_area,
    find_split,
    load_coco,
    load_split,
    read_image,
    video_frames,
)

_PIPELINE = ("Letterbox", "letterbox", "letterbox_params", "make_batches", "benchmark", "hsv_jitter", "flip")

__all__ = [
    "KEYPOINT_NAMES",
    "SPLITS",
    "CocoSet",
    "DatasetError",
    "Sample",
    "decode_image",
    "default_area",
    "find_split",
    "load_coco",
    "load_split",
    "read_image",
    "video_frames",
    *_PIPELINE,
]


def __getattr__(name):
    # Lazy so that `import fishjax.data` does not pull in OpenCV.
    if name in _PIPELINE:
        from fishjax.data import pipeline

        return getattr(pipeline, name)
    raise AttributeError(f"module 'fishjax.data' has no attribute {name!r}")
