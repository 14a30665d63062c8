"""Argument types and helpers shared by the subcommands' parsers (fishjax/cli.py, fishjax/track/cli.py,
fishjax/formation/cli.py): each of those imports from here, never from another's module."""

from __future__ import annotations

import argparse
import sys
import warnings
from pathlib import Path

from fishjax.data.inputs import decode_image


def warnings_to_stderr() -> None:
    """Warnings (skipped images and frames, truncated video, ...) as one 'warning: ...' line each on stderr."""
    warnings.simplefilter("always")
    warnings.showwarning = lambda msg, cat, *a, **k: print(f"warning: {msg}", file=sys.stderr)


def default_refine(args):
    """--refine / --no-refine as given; unsaid, the bundled refiner with the bundled TAB and none with
    a checkpoint of the user's (the refiner was trained on our synthetic robots; a user's network may
    have been trained on robots that look otherwise, and experiments/tab/train_refiner.py trains a
    refiner on their labels)."""
    if args.refine is not None:
        return args.refine
    return getattr(args, "checkpoint", None) is None


REFINE_HELP = (
    "move each part found to where the keypoint refiner sees it at native resolution "
    "(fishjax.tab.refine): the bundled refiner, or the file given"
)


def positive_float(text: str) -> float:
    """argparse type: a float > 0."""
    try:
        x = float(text)
    except ValueError:
        x = float("nan")
    if not (x > 0 and x < float("inf")):
        raise argparse.ArgumentTypeError(f"must be a finite number > 0, got {text!r}")
    return x


def robot_length_arg(text: str):
    """argparse type of --robot-length: a length in px (> 0) or "auto"."""
    if text == "auto":
        return "auto"
    try:
        return positive_float(text)
    except argparse.ArgumentTypeError:
        raise argparse.ArgumentTypeError(f"expected a length in px (a number > 0) or 'auto', got {text!r}") from None


def int_at_least(low: int):
    """argparse type: an integer >= low (its name in argparse's messages: 'int >= low')."""

    def parse(text: str) -> int:
        try:
            x = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected an integer >= {low}, got {text!r}") from None
        if x < low:
            raise argparse.ArgumentTypeError(f"must be an integer >= {low}, got {x}")
        return x

    parse.__name__ = f"int >= {low}"
    return parse


def robot_length_for(arg, images, checkpoint=None) -> tuple[float | None, tuple[int, int]]:
    """(--robot-length as a length or None, the frame size it is in) given the source's first images:
    "auto" measures it on them (`tab.predict.estimate_robot_length`) and says so on stderr."""
    images = list(images)
    if arg is None:
        return None, (752, 480)
    if not images:
        raise ValueError("no readable image in the source to measure --robot-length against")
    frame_wh = (images[0].shape[1], images[0].shape[0])
    if arg != "auto":
        return arg, frame_wh
    from fishjax.tab.predict import estimate_robot_length

    length, rounds = estimate_robot_length(images, checkpoint)
    steps = "; ".join(
        ("as trained" if r["run_at"] is None else f"at {r['run_at']:.1f}")
        + f": {r['robots']} robots, {r['estimate']:.1f}"
        for r in rounds
    )
    print(
        f"robot length: {length:.1f} px in {frame_wh[0]}x{frame_wh[1]} frames, measured on {len(images[:8])} "
        f"of them ({steps})",
        file=sys.stderr,
    )
    return length, frame_wh


def first_images(files, n: int = 8) -> list:
    """The first n readable images of files (what --robot-length is measured against); truncated
    files are passed over as prediction skips them."""
    out = []
    for f in files:
        img = decode_image(Path(f))
        if not isinstance(img, str) and img is not None and img.ndim == 3:
            out.append(img)
            if len(out) == n:
                break
    return out
