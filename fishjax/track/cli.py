"""Command-line parsers of `fishjax track`, `fishjax eval track` and `fishjax bench track`.

fishjax/cli.py wires them in::

    from fishjax.track.cli import add_track_parser, add_eval_track_parser, add_bench_track_parser
    add_track_parser(sub)          # sub = the top-level subparsers
    add_eval_track_parser(ev)      # ev  = the subparsers of `fishjax eval`
    add_bench_track_parser(bench)  # bench = the subparsers of `fishjax bench`

Each sets `func` to one of the run_* functions below (args -> exit code).  Stand-alone:
`python -m fishjax.track.cli track|eval track|bench track ...`.
"""

from __future__ import annotations

import argparse
import json
import sys

from fishjax.cli_args import int_at_least, robot_length_arg, robot_length_for, warnings_to_stderr


def _tracker_config(args):
    from fishjax.track.tracker import TrackerConfig

    return TrackerConfig(robots=args.robots, full_every=args.full_every, crop=args.crop, max_tracks=args.max_tracks)


def crop_arg(text: str) -> int:
    """argparse type of --crop: a positive multiple of 32 (the network's coarsest stride)."""
    x = int_at_least(32)(text)
    if x % 32:
        raise argparse.ArgumentTypeError(f"must be a multiple of 32, got {x}")
    return x


def run_track(args) -> int:
    from fishjax.runtime import stop_requested
    from fishjax.track.pipeline import TrackingInterrupted, build_tracker, format_summary, summary_path, track_source

    warnings_to_stderr()
    length, frame_wh = robot_length_for(
        args.robot_length, _first_frames(args) if args.robot_length else [], args.checkpoint
    )
    tracker = build_tracker(
        args.checkpoint,
        iol=args.iol,
        cfg=_tracker_config(args),
        robot_length=length,
        frame_wh=frame_wh,
        refine=args.refine,
    )
    if stop_requested():  # a Ctrl-C during start-up that Python dropped: nothing is written
        raise KeyboardInterrupt
    try:
        summary = track_source(
            args.source,
            args.out,
            tracker,
            render=args.render,
            progress=not args.quiet,
            max_frames=args.max_frames,
            video=args.video,
        )
    except TrackingInterrupted as stop:  # Ctrl-C, how a camera run ends: what was tracked is written
        summary = stop.summary
        print(f"stopped (Ctrl-C) after {summary['frames']} frames", file=sys.stderr)
    if args.json:
        print(json.dumps({k: v for k, v in summary.items() if k not in ("paths", "skipped_frames")}))
    else:
        print(format_summary(summary, args.out))
        print(f"summary -> {summary_path(args.out)}" + (f"; overlay -> {args.render}" if args.render else ""))
    return 0


def _first_frames(args, n: int = 8) -> list:
    """The source's first n usable frames: what `--robot-length` is measured against (a camera gives
    them up to the tracker)."""
    from fishjax.track.sources import open_source

    frames = []
    for frame in open_source(args.source, max_frames=args.max_frames, video=args.video):
        frames.append(frame.image)
        if len(frames) == n:
            break
    if not frames:
        raise ValueError(f"{args.source}: no usable frame to measure --robot-length against")
    return frames


def run_eval_track(args) -> int:
    from fishjax.track.evaluate import evaluate_tracks, format_report

    report = evaluate_tracks(args.gt, args.tracks, radius_px=args.radius)
    print(json.dumps(report) if args.json else format_report(report))
    return 0


def run_bench_track(args) -> int:
    from fishjax.track.bench import bench_track, format_bench

    warnings_to_stderr()
    r = bench_track(
        checkpoint=args.checkpoint,
        data=args.data,
        frames=args.frames,
        robots=args.robots,
        seed=args.seed,
        iol=args.iol,
        exactly_n=not args.unknown_n,
        warmup=args.warmup,
        progress=not args.quiet and not args.json,
    )
    print(json.dumps(r) if args.json else format_bench(r))
    return 0


def add_track_parser(subparsers) -> argparse.ArgumentParser:
    p = subparsers.add_parser(
        "track",
        help="track robots in a video: identities and keypoints -> tracks.csv",
        description="The TAB-IOL tracking loop (the paper's Fig. 5): TAB on the whole frame at the start, when a "
        "robot goes missing or a new one appears and every K frames; otherwise one crop per robot "
        "around its IOL-predicted body point, all crops through TAB in one batch; Hungarian matching "
        "gated by the predicted Gaussians; head/tail flips corrected by heading continuity. SOURCE is "
        "a video file, a folder of frames (sorted by name), a COCO video json (frames in frame_index "
        "order) or a camera index. Unreadable, truncated or wrongly sized frames are skipped with a "
        "warning and counted.",
    )
    p.add_argument("source", help="video file, folder of frames, COCO video json, or camera index (0, 1, ...)")
    p.add_argument(
        "--out",
        required=True,
        help="tracks.csv (frame, file_name, track_id, head_x, head_y, body_x, "
        "body_y, tail_x, tail_y, score; native px); a <stem>.summary.json "
        "goes beside it",
    )
    p.add_argument(
        "--render", default=None, metavar="OVERLAY.mp4", help="write an overlay video (skeletons, ids, trails)"
    )
    p.add_argument(
        "--robots",
        type=int_at_least(1),
        default=None,
        metavar="N",
        help="exactly-N mode: N robots are in the pool (ids 0..N-1, a lost id is re-found)",
    )
    p.add_argument("--checkpoint", default=None, help="TAB weights file or training workdir (default: bundled)")
    p.add_argument(
        "--robot-length",
        type=robot_length_arg,
        default=None,
        metavar="PX|auto",
        help="the robots' median head-body-tail length in the frames' px, when they look larger or "
        "smaller than ours (~96 px at 752x480; fishjax check prints it as 'robot length' for a labelled set): TAB's "
        "input is resized so they look as trained, and the tracker's gates follow them; 'auto' "
        "measures it on the first 8 frames",
    )
    p.add_argument(
        "--refine",
        nargs="?",
        const=True,
        default=False,
        metavar="REFINER",
        help="move each detected part with the keypoint refiner (as `fishjax predict --refine`)",
    )
    p.add_argument(
        "--iol",
        default="iol_t30",
        help="next-frame predictor: iol_t30 (default), iol_t10, an IOL weights file, or kalman",
    )
    p.add_argument(
        "--full-every",
        type=int_at_least(0),
        default=25,
        metavar="K",
        help="whole frame at least every K frames (default 25); 0: only when needed (the first frame, a robot "
        "missing or a new one seen, fewer robots than --robots); negative values are refused",
    )
    p.add_argument(
        "--crop", type=crop_arg, default=96, help="ROI crop side in network px, a multiple of 32 (default 96)"
    )
    p.add_argument(
        "--max-tracks", type=int_at_least(1), default=8, help="track slots when --robots is not given (default 8)"
    )
    p.add_argument(
        "--max-frames", type=int_at_least(1), default=None, metavar="N", help="stop after this many source positions"
    )
    p.add_argument(
        "--video",
        default=None,
        metavar="NAME",
        help="the video to track, when SOURCE is a COCO json holding several (their 'video' fields)",
    )
    p.add_argument("--json", action="store_true", help="print the summary as one JSON object")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(func=run_track)
    return p


def add_eval_track_parser(eval_subparsers) -> argparse.ArgumentParser:
    q = eval_subparsers.add_parser(
        "track",
        help="MOTA, IDF1, ID switches (body point, 20 px), RMSE of matched tracks, reversed headings, ROI share",
        description="CLEAR-MOT and identity metrics of point tracks with py-motmetrics: the body point matched "
        "within 20 px; per-keypoint RMSE of matched tracks; the share of frames served by the ROI path "
        "(read from the <stem>.summary.json that fishjax track writes).",
    )
    q.add_argument("--gt", required=True, help="COCO video json with track_id per annotation (e.g. testVideos.json)")
    q.add_argument("--tracks", required=True, help="tracks.csv written by fishjax track")
    q.add_argument("--radius", type=float, default=20.0, help=argparse.SUPPRESS)
    q.add_argument(
        "--json",
        action="store_true",
        help="print one JSON object (mota, idf1, id_switches, rmse_head, rmse_body, rmse_tail, roi_share, ...)",
    )
    q.set_defaults(func=run_eval_track)
    return q


def add_bench_track_parser(bench_subparsers) -> argparse.ArgumentParser:
    q = bench_subparsers.add_parser(
        "track",
        help="speed of the tracking loop (200 frames, 5 robots), stage by stage",
        description="Run the tracking loop on a 200-frame, 5-robot synthetic video (seed 101, rendered once into "
        "~/.cache/fishjax) with the bundled weights: per-frame median ms of decode, TAB whole frame, "
        "TAB ROI batch, parsing, IOL and association after warm-up, compile time apart.",
    )
    q.add_argument("--checkpoint", default=None, help="TAB weights (default: bundled)")
    q.add_argument(
        "--data", default=None, help="dataset root with testing/testVideos.json instead of the synthetic video"
    )
    q.add_argument(
        "--frames",
        type=int_at_least(1),
        default=200,
        help="frames of the synthetic video, or the first of --data's (default 200)",
    )
    q.add_argument(
        "--robots",
        type=int_at_least(1),
        default=5,
        help="robots in the synthetic video, and the N the tracker is told unless --unknown-n (default 5)",
    )
    q.add_argument("--seed", type=int, default=101, help="synthetic video seed (default 101: not a training seed)")
    q.add_argument("--iol", default="iol_t30", help="iol_t30 (default), iol_t10, a file, or kalman")
    q.add_argument("--unknown-n", action="store_true", help="track without telling the tracker N")
    q.add_argument("--warmup", type=int, default=10, help="frames left out of the medians (default 10)")
    q.add_argument(
        "--json",
        action="store_true",
        help="print one JSON object (pipeline_ms, pipeline_fps, decode_ms, tab_frame_ms, roi_ms, parse_ms, "
        "iol_ms, assoc_ms, compile_s, ...)",
    )
    q.add_argument("--quiet", action="store_true", help="no progress bar")
    q.set_defaults(func=run_bench_track)
    return q


def build_parser() -> argparse.ArgumentParser:
    """A stand-alone parser with the three commands (fishjax/cli.py has the real one)."""
    parser = argparse.ArgumentParser(prog="python -m fishjax.track.cli")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)
    add_track_parser(sub)
    ev = sub.add_parser("eval", help="score tracks").add_subparsers(dest="what", metavar="WHAT", required=True)
    add_eval_track_parser(ev)
    bench = sub.add_parser("bench", help="benchmarks").add_subparsers(dest="what", metavar="WHAT", required=True)
    add_bench_track_parser(bench)
    return parser


def main(argv=None) -> int:
    args = build_parser().parse_args(argv)
    from fishjax.runtime import catch_ctrl_c, stop_requested

    catch_ctrl_c()
    try:
        if stop_requested():  # pressed while Python was importing, and dropped there
            raise KeyboardInterrupt
        from fishjax.runtime import enable_compilation_cache

        enable_compilation_cache()
        return args.func(args)
    except (ValueError, FileNotFoundError) as e:
        print(f"fishjax {args.command}: error: {e}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:  # Ctrl-C outside the loops that handle it (start-up, the last lines): no traceback
        print(f"fishjax {args.command}: stopped (Ctrl-C)", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
