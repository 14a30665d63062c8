"""fishjax: pose estimation, tracking and formation control of fish-like robots.

Each subcommand parses its arguments and calls one function that tests call directly.
"""

from __future__ import annotations

import argparse
import os
import sys
import time

from fishjax.cli_args import (
    REFINE_HELP,
    default_refine,
    first_images,
    positive_float,
    robot_length_arg,
    robot_length_for,
    warnings_to_stderr,
)


def _synth(args) -> int:
    from fishjax.data.synth import SynthConfig, write_dataset

    cfg = SynthConfig(
        train_images=args.train_images,
        test_images=args.test_images,
        train_frames=args.train_frames,
        test_frames=args.test_frames,
        robots=args.robots,
        workers=args.workers,
    )
    t0 = time.perf_counter()
    written = write_dataset(args.out, args.seed, cfg, progress=not args.quiet)
    dt = time.perf_counter() - t0
    n = sum(cfg.count(name) for name in written)
    for name, path in written.items():
        print(f"{name:12s} {cfg.count(name):5d} frames -> {path}")
    print(f"wrote {n} frames to {args.out} in {dt:.1f} s ({n / max(dt, 1e-9):.0f} frames/s)")
    return 0


def _check(args) -> int:
    import json

    from fishjax.data.check import check_dataset, format_check, unusable_splits

    report = check_dataset(args.dataset, args.max_images)
    print(json.dumps(report, indent=1, default=str) if args.json else format_check(report))
    bad = unusable_splits(report)
    if bad:  # a script must see a split it cannot use
        print(f"fishjax check: error: no usable image in {', '.join(bad)}", file=sys.stderr)
    return 1 if bad else 0


def _eval_pose(args) -> int:
    import json

    from fishjax.eval import evaluate_pose, format_report

    report = evaluate_pose(args.gt, args.pred, image_dir=args.image_dir)
    print(json.dumps(report) if args.json else format_report(report))
    return 0


def _train_tab(args) -> int:
    from fishjax.config import load_config
    from fishjax.tab.train import train_and_evaluate

    warnings_to_stderr()
    cfg = load_config(args.config, args.set)
    last = train_and_evaluate(cfg, args.workdir, progress=not args.quiet)
    print(
        f"step {last.get('step')}: loss {last.get('loss', float('nan')):.4f}; weights, log.jsonl and loss.png "
        f"in {args.workdir}"
    )
    return 0


def _train_iol(args) -> int:
    import json

    from fishjax.config import load_config
    from fishjax.iol.train import train_iol

    cfg = load_config(args.config, args.set)
    metrics = train_iol(cfg, args.workdir, progress=not args.quiet)
    print(json.dumps(metrics))
    return 0


def _eval_iol(args) -> int:
    import json
    import warnings

    from fishjax.iol.evaluate import evaluate_iol, format_table

    weights = {}
    for item in args.weights:
        name, sep, path = item.partition("=")
        if not sep:
            raise ValueError(f"--weights {item!r}: expected NAME=FILE")
        weights[name] = path
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        result = evaluate_iol(
            args.gt, weights=weights or None, models=tuple(args.models), mode=args.mode, start_frame=args.start_frame
        )
    for w in caught:
        print(f"warning: {w.message}", file=sys.stderr)
    if args.json:
        print(json.dumps({name: {k: r[k] for k in ("head", "body", "tail", "fps")} for name, r in result.items()}))
    else:
        print(format_table(result))
    return 0


def _bench_tab(args) -> int:
    import json

    from fishjax.tab.bench import bench_tab, format_bench

    r = bench_tab(
        args.checkpoint,
        n_frames=args.frames,
        reps=args.reps,
        flip=args.flip,
        robot_length=args.robot_length,
        refine=default_refine(args),
    )
    print(json.dumps(r) if args.json else format_bench(r))
    return 0


def _predict(args) -> int:
    import json
    from pathlib import Path

    from fishjax.data.inputs import folder_images, output_path
    from fishjax.tab.predict import Predictor

    warnings_to_stderr()
    out = output_path(args.out)  # before any work: a path that cannot be written loses nothing
    source = Path(args.source)
    if source.is_dir():
        files = folder_images(source)[0]
    elif source.suffix.lower() == ".json":
        from fishjax.data import load_coco

        coco = load_coco(source, on_error="skip", labels=False)  # prediction needs no labels
        for line in coco.skips.lines():
            print(f"warning: {line}", file=sys.stderr)
        files = [s.path for s in coco.samples]
    elif not source.exists():
        raise FileNotFoundError(f"{source}: no such file or folder")
    else:
        raise ValueError(f"{source}: expected a COCO json or a folder of images")
    length, frame_wh = robot_length_for(
        args.robot_length, first_images(files) if args.robot_length else [], args.checkpoint
    )
    predictor = Predictor.from_file(
        args.checkpoint, flip=args.flip, robot_length=length, frame_wh=frame_wh, refine=default_refine(args)
    )
    if source.is_dir():
        results = predictor.predict_folder(source, progress=not args.quiet)
    else:
        results = predictor.predict_coco(coco, progress=not args.quiet)
    if out is None:  # "-": the results are stdout, the summary goes to stderr
        print(json.dumps(results))
    else:
        out.write_text(json.dumps(results))
    print(predictor.report(results, args.out if out else "stdout"), file=sys.stderr if out is None else sys.stdout)
    return 0


def build_parser() -> argparse.ArgumentParser:
    from fishjax.formation.cli import add_parser as add_formation_parser
    from fishjax.realtime.cli import add_parsers as add_realtime_parsers
    from fishjax.track.cli import add_bench_track_parser, add_eval_track_parser, add_track_parser

    parser = argparse.ArgumentParser(prog="fishjax", description=__doc__.splitlines()[0])
    from fishjax import __version__

    parser.add_argument("--version", action="version", version=f"fishjax {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")

    p = sub.add_parser(
        "synth",
        help="write a synthetic dataset in the real dataset's layout",
        description="Render synthetic frames of the pool with exact COCO keypoint labels, in the "
        "Robotic-Fish-Pose-Dataset layout (training/, testing/). A count of 0 skips a split.",
    )
    p.add_argument("--out", required=True, help="output folder (created)")
    p.add_argument("--seed", type=int, default=0, help="random seed; the same seed gives the same files")
    p.add_argument("--train-images", type=int, default=800, help="training/trainImages stills (default 800)")
    p.add_argument("--test-images", type=int, default=300, help="testing/testImages stills (default 300)")
    p.add_argument("--train-frames", type=int, default=300, help="training/trainVideos frames (default 300)")
    p.add_argument("--test-frames", type=int, default=200, help="testing/testVideos frames (default 200)")
    p.add_argument("--robots", type=int, default=5, help="robots in the videos (default 5)")
    p.add_argument(
        "--workers", type=int, default=0, help="render processes (default: one per core; 1 renders in this process)"
    )
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(func=_synth)

    p = sub.add_parser(
        "check",
        help="validate a dataset and print its label statistics",
        description="Load every split of a dataset in the Robotic-Fish-Pose-Dataset layout (the real "
        "one or a synthetic one), report images skipped and why, and measure the labels: "
        "body points on robot-coloured pixels, robot length, identities in videos.",
    )
    p.add_argument("dataset", help="dataset root (the folder holding training/ and testing/, or its parent)")
    p.add_argument("--max-images", type=int, default=None, help="read at most this many images per split")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.set_defaults(func=_check)

    p = sub.add_parser(
        "train",
        help="train a model from a config file (tab, iol)",
        description="Train from an experiment config (a Python file with get_config()). A rerun "
        "in the same workdir resumes from its last checkpoint.",
    )
    tr = p.add_subparsers(dest="what", metavar="WHAT", required=True)
    q = tr.add_parser("tab", help="the TAB pose estimator", description="Train TAB (EfficientNet + YOLOv3 + OpenPose).")
    q.add_argument("--config", required=True, help="experiment file, e.g. experiments/tab/cpu_synth.py")
    q.add_argument("--workdir", required=True, help="checkpoints, log.jsonl, loss.png and weights go here")
    q.add_argument(
        "--set",
        nargs="*",
        default=[],
        metavar="KEY=VALUE",
        help="override config fields, e.g. steps=100 model.backbone=tiny data=data/synth",
    )
    q.add_argument("--quiet", action="store_true", help="no progress bar")
    q.set_defaults(func=_train_tab)

    q = tr.add_parser(
        "iol",
        help="the IOL / IL / OL keypoint predictor",
        description="Train IOL (per-keypoint LSTMs + common LSTM -> bivariate Gaussians) on simulated "
        "tracks, e.g. experiments/iol/iol_t10.py, iol_t30.py, il_t30.py, ol_t30.py.",
    )
    q.add_argument("--config", required=True, help="experiment file, e.g. experiments/iol/iol_t30.py")
    q.add_argument("--workdir", required=True, help="checkpoints, log.jsonl, loss.png and weights.msgpack go here")
    q.add_argument("--set", nargs="*", default=[], metavar="KEY=VALUE", help="override config fields, e.g. steps=100")
    q.add_argument("--quiet", action="store_true", help="no progress bar")
    q.set_defaults(func=_train_iol)

    p = sub.add_parser(
        "predict",
        help="run TAB on a COCO json or a folder of images -> COCO results",
        description="Pose estimation with TAB. SOURCE is a COCO keypoint json (images in the folder "
        "named like it: trainImages.json -> trainImages/) or a folder of images "
        "(image_id = file stem). Writes COCO keypoint results in native pixels.",
    )
    p.add_argument("source", help="a COCO keypoint json (its labels are not read) or a folder of images")
    p.add_argument(
        "--out",
        required=True,
        help="results json (its folder is created; checked before any image is read); - writes them to stdout",
    )
    p.add_argument("--checkpoint", default=None, help="weights file or training workdir (default: bundled)")
    p.add_argument(
        "--flip",
        action="store_true",
        help="average the estimator maps over each image and its mirror (more precise where robots "
        "touch, ~1.56x the time per frame)",
    )
    p.add_argument(
        "--refine",
        nargs="?",
        const=True,
        default=None,
        metavar="REFINER",
        help=REFINE_HELP + " (default: on with the bundled TAB, off with --checkpoint, as the bundled "
        "refiner was trained on our synthetic robots; experiments/tab/train_refiner.py trains one on your labels)",
    )
    p.add_argument(
        "--no-refine",
        dest="refine",
        action="store_const",
        const=False,
        help="report the parts as TAB's maps place them, without the refiner",
    )
    p.add_argument(
        "--robot-length",
        type=robot_length_arg,
        default=None,
        metavar="PX|auto",
        help="your robots' head-body-tail length in your frames' pixels (fishjax check prints it as "
        "'robot length' for a labelled set; ours ~96 px at 752x480), when they look larger or smaller than "
        "ours: the input is resized so they appear at the size the weights were trained on; "
        "'auto' measures it on the first 8 images",
    )
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(func=_predict)

    p = sub.add_parser(
        "eval",
        help="score predictions: pose (OKS AP, PCK), iol (next-frame error), track (MOTA, IDF1)",
        description="Score predictions by the evaluation protocol of DESIGN.md.",
    )
    ev = p.add_subparsers(dest="what", metavar="WHAT", required=True)
    q = ev.add_parser(
        "pose",
        help="OKS AP / AP50 / AP75 (pycocotools, sigma 0.063), PCK at 2/5/10 px, RMSE",
        description="OKS average precision with pycocotools COCOeval(iouType='keypoints'), "
        "kpt_oks_sigmas 0.063 for head, body, tail and GT area = silhouette area (0.10 L^2 "
        "when the file has none); PCK at 2 / 5 / 10 px and per-keypoint RMSE in pixels.",
    )
    q.add_argument("--gt", required=True, help="COCO keypoint json with the ground truth")
    q.add_argument("--pred", required=True, help="COCO keypoint results json (fishjax predict writes one)")
    q.add_argument("--image-dir", default=None, help=argparse.SUPPRESS)
    q.add_argument(
        "--json",
        action="store_true",
        help="print one JSON object (AP, AP50, AP75, PCK2, PCK5, PCK10, rmse_head, rmse_body, rmse_tail)",
    )
    q.set_defaults(func=_eval_pose)
    q = ev.add_parser(
        "iol",
        help="next-frame keypoint error of IOL (T=30, T=10), IL, OL and Kalman (Tables II, IV)",
        description="Given ground-truth histories from a COCO video file, predict every robot's next "
        "keypoints and report the mean error in pixels per keypoint (targets from frame "
        "--start-frame on, visible ones only) and each predictor's frames per second "
        "(update + predict of all robots, median after warm-up).",
    )
    q.add_argument("--gt", required=True, help="COCO video json (e.g. testing/testVideos.json)")
    q.add_argument(
        "--models",
        nargs="*",
        default=["iol_t30", "iol_t10", "il", "ol", "kalman"],
        choices=["iol_t30", "iol_t10", "il", "ol", "kalman"],
        metavar="MODEL",
        help="the predictors to score, any of iol_t30 iol_t10 il ol kalman (default: all five)",
    )
    q.add_argument("--weights", nargs="*", default=[], metavar="NAME=FILE", help="weights instead of the bundled ones")
    q.add_argument(
        "--mode",
        choices=["window", "stream"],
        default="window",
        help="window: the paper's fresh scan over the last T frames; stream: one LSTM step per frame",
    )
    q.add_argument("--start-frame", type=int, default=30, help="first scored frame (default 30)")
    q.add_argument("--json", action="store_true", help='one object {"iol_t30": {"head", "body", "tail", "fps"}, ...}')
    q.set_defaults(func=_eval_iol)
    add_eval_track_parser(ev)

    p = sub.add_parser(
        "bench",
        help="time the pipeline on this machine: tab, track",
        description="Median per-frame times after warm-up, compile time apart.",
    )
    bn = p.add_subparsers(dest="what", metavar="WHAT", required=True)
    q = bn.add_parser(
        "tab",
        help="decode + resize + network + parsing of one 752x480 frame",
        description="Time TAB on JPEG frames of a synthetic 5-robot video: decode, letterbox, the "
        "jitted network (batch 1) and parsing, median ms per frame after warm-up.",
    )
    q.add_argument("--checkpoint", default=None, help="weights file or training workdir (default: bundled)")
    q.add_argument("--frames", type=int, default=20, help="distinct frames (default 20)")
    q.add_argument("--reps", type=int, default=3, help="passes over the frames (default 3)")
    q.add_argument("--flip", action="store_true", help="time it with flip averaging (as `fishjax predict --flip`)")
    q.add_argument(
        "--refine",
        nargs="?",
        const=True,
        default=None,
        metavar="REFINER",
        help="time it with the keypoint refiner, as `fishjax predict` runs it "
        "(the bundled refiner, or the file given; default: with the bundled TAB only)",
    )
    q.add_argument(
        "--no-refine",
        dest="refine",
        action="store_const",
        const=False,
        help="time it without the refiner (as `fishjax predict --no-refine`)",
    )
    q.add_argument(
        "--robot-length",
        type=positive_float,
        default=None,
        metavar="PX",
        help="time it at the input size `fishjax predict --robot-length PX` uses (752x480 frames)",
    )
    q.add_argument("--json", action="store_true", help="print one JSON object (tab_full_ms, compile_s, ...)")
    q.set_defaults(func=_bench_tab)
    add_bench_track_parser(bn)

    add_track_parser(sub)
    add_formation_parser(sub)
    add_realtime_parsers(sub)  # live, calibrate, sim serve
    return parser


def main(argv=None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if not getattr(args, "func", None):
        parser.print_help()
        return 0
    from fishjax.runtime import catch_ctrl_c, stop_requested

    catch_ctrl_c()
    try:
        if stop_requested():  # pressed while Python was importing, and dropped there
            raise KeyboardInterrupt
        from fishjax.runtime import enable_compilation_cache

        enable_compilation_cache()
        return args.func(args)
    except (ValueError, FileNotFoundError) as e:  # bad input (DatasetError too): a message, not a traceback
        print(f"fishjax {args.command}: error: {e}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:  # Ctrl-C outside the loops that handle it (start-up, the last lines): no traceback
        print(f"fishjax {args.command}: stopped (Ctrl-C)", file=sys.stderr)
        return 130
    except BrokenPipeError:  # `fishjax eval track ... | head`: the reader has what it wanted, no traceback
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())  # nothing left to flush at exit
        return 141


if __name__ == "__main__":
    sys.exit(main())
