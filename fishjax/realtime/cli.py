"""Parsers of `fishjax live`, `fishjax calibrate`, `fishjax sim serve` and `fishjax formation run`.

fishjax/cli.py calls `add_parsers(sub)` (live, calibrate, sim); fishjax/formation/cli.py calls
`add_formation_run_parser(sub)` with its own subparsers.  Each sets `func` to a run_* function below
(args -> exit code) that calls one library function.
"""

from __future__ import annotations

import argparse
import json
import signal
import sys
import time

from fishjax.cli_args import positive_float


def _term_as_interrupt():
    """SIGTERM ends a live command as Ctrl-C does: files written, summary printed."""

    def handler(signum, frame):
        raise KeyboardInterrupt

    try:
        signal.signal(signal.SIGTERM, handler)
    except ValueError:  # not the main thread (a test calling run_* on a thread)
        pass


class StatusLine:
    """One status line on stderr: rewritten in place on a terminal, a new line every `every_s` otherwise."""

    def __init__(self, quiet: bool = False, every_s: float | None = None):
        self.quiet = quiet
        self.tty = sys.stderr.isatty()
        self.every_s = every_s if every_s is not None else (0.5 if self.tty else 5.0)
        self.last = 0.0

    def show(self, text_fn):
        now = time.monotonic()
        if self.quiet or now - self.last < self.every_s:
            return
        self.last = now
        if self.tty:
            print("\r" + text_fn()[:200].ljust(120), end="", file=sys.stderr, flush=True)
        else:
            print(text_fn(), file=sys.stderr, flush=True)

    def done(self):
        if self.tty and not self.quiet and self.last:
            print(file=sys.stderr)


def format_live_summary(s: dict) -> str:
    return (
        f"{s['frames_tracked']} frames tracked of {s['frames_captured']} captured, {s['dropped']} dropped "
        f"({100 * s['dropped_frac']:.1f} %), {s['corrupt']} corrupt, {s['stalls']} stalls "
        f"({s['reconnects']} reconnects, longest gap {s['longest_gap_s']:.2f} s); "
        f"latency median {s['latency_ms_median']} ms, p90 {s['latency_ms_p90']} ms; "
        f"{s['poses_per_s']} poses/s; {s['sent']} datagrams sent, {s['send_errors']} send errors "
        f"(a receiver gone {s['receiver_gone']} times); "
        f"{s['identities']} identities"
    )


def run_live(args) -> int:
    from fishjax.realtime.loop import LiveTracker

    _term_as_interrupt()
    if args.robots is not None and args.robots < 1:
        raise ValueError(f"--robots must be >= 1, got {args.robots}")
    status = StatusLine(args.quiet)
    lt = LiveTracker(
        args.source,
        robots=args.robots,
        calib=args.calib,
        checkpoint=args.checkpoint,
        iol=args.iol,
        publish=args.publish,
        out=args.out,
        record=args.record,
        realtime=not args.fast,
        max_frames=args.max_frames,
        max_seconds=args.max_seconds,
        stall_s=args.stall_s,
    )
    if not args.quiet:
        print(
            f"live: tracker compiled in {lt.compile_s.get('total_s', 0):.1f} s; reading {args.source}", file=sys.stderr
        )
    try:
        for _ in lt.run():
            status.show(lt.status)
    except KeyboardInterrupt:  # Ctrl-C: how a camera run ends; what was tracked is written
        lt.interrupted = True
    status.done()
    s = lt.close()
    if args.json:
        print(json.dumps(s))
    else:
        print(format_live_summary(s))
        print(f"tracks -> {args.out}, summary -> {lt.out.with_name(lt.out.stem + '.summary.json')}", end="")
        print(f"; recording -> {args.record}" if args.record else "")
    return 0


def run_calibrate(args) -> int:
    from fishjax.realtime.calib import Calibration, find_corners, parse_corners

    wh = tuple(args.pool_m)
    if args.corners:
        cal = Calibration.from_corners(parse_corners(args.corners), wh, image_wh=args.image_wh)
    elif args.frame:
        import cv2

        img = cv2.imread(args.frame, cv2.IMREAD_COLOR)
        if img is None:
            raise ValueError(f"{args.frame}: not an image")
        cal = Calibration.from_corners(find_corners(img, pool_wh_m=wh), wh, image_wh=(img.shape[1], img.shape[0]))
        cal = Calibration(cal.h_m_to_px, cal.pool_wh_m, cal.image_wh, "frame")
    else:
        cal = Calibration.default()
    path = cal.save(args.out)
    c = cal.corners_px()
    print(
        f"{cal.source}: pool corners at {', '.join(f'({x:.1f}, {y:.1f})' for x, y in c)} px, "
        f"{cal.px_per_m():.1f} px/m at the centre -> {path}"
    )
    return 0


def run_sim_serve(args) -> int:
    from fishjax.realtime.pool import serve

    _term_as_interrupt()
    summary = serve(
        robots=args.robots,
        port=args.port,
        command_port=args.command_port,
        host=args.host,
        noise=args.noise,
        seed=args.seed,
        fps=args.fps,
        duration_s=args.duration_s,
        truth=args.truth,
        quality=args.quality,
        quiet=args.quiet,
    )
    print(json.dumps(summary) if args.json else _format_pool(summary))
    return 0


def _format_pool(s: dict) -> str:
    return (
        f"served {s['frames']} frames in {s['wall_s']:.1f} s ({s['fps']:.2f} fps; render median {s['render_ms_median']} ms, "
        f"{s['late_frames']} late); commands: {s['commands']} received, {s['periods_with_command_frac'] * 100:.1f} % of "
        f"the periods from the first to the last had one (longest gap {s['longest_command_gap_periods']} periods), "
        f"frame -> command median {s['frame_to_command_ms_median']} ms; "
        f"stalls {s['stalls_injected']}, corrupt frames {s['corrupt_injected']} injected"
    )


def run_formation_run(args) -> int:
    from fishjax.realtime.control import run_formation

    _term_as_interrupt()
    summary = run_formation(
        args.source,
        args.commands,
        controller=args.controller,
        weights=args.weights,
        safety=args.safety,
        robots=args.robots,
        calib=args.calib,
        first_s=args.first_s,
        next_s=args.next_s,
        identify_s=args.identify_s,
        out=args.out,
        publish=args.publish,
        checkpoint=args.checkpoint,
        quiet=args.quiet,
    )
    if args.json:
        print(json.dumps(summary))
    else:
        from fishjax.realtime.control import format_summary

        print(format_summary(summary))
    return 0


def _live_args(p, robots_default=None):
    p.add_argument(
        "--robots", type=int, default=robots_default, metavar="N", help="exactly-N mode: N robots in the pool"
    )
    p.add_argument(
        "--calib",
        default=None,
        metavar="calib.json|default",
        help="pool metres in the datagrams (pool_m): a file from `fishjax calibrate`, or 'default' (our camera model)",
    )
    p.add_argument("--checkpoint", default=None, help="TAB weights (default: bundled)")
    p.add_argument("--iol", default="iol_t30", help="next-frame predictor: iol_t30 (default), iol_t10, a file, kalman")
    p.add_argument(
        "--stall-s",
        type=positive_float,
        default=1.0,
        help="a live source silent this long is counted as stalled and reopened (default 1 s)",
    )
    p.add_argument("--quiet", action="store_true", help="no status line")
    p.add_argument("--json", action="store_true", help="print the summary as one JSON object")


def add_parsers(subparsers) -> None:
    """`live`, `calibrate` and `sim` (serve) on the top-level subparsers."""
    p = subparsers.add_parser(
        "live",
        help="track a camera / stream / video live: one UDP JSON datagram per tracked frame",
        description="Capture runs on its own thread and keeps only the newest frame (frames the tracker had no "
        "time for are counted as dropped, never queued); the tracker works on the newest frame; each tracked "
        "frame is published as one UDP datagram of JSON (README, 'Live, closed-loop use'). A stalled stream is "
        "reopened; a receiver that is gone costs nothing. Ctrl-C, or the end of the stream, writes the tracks and "
        "the summary.",
    )
    p.add_argument(
        "source", help="camera index (0, 1, ...), an MJPEG/HTTP or RTSP URL, or a video file (played as if live)"
    )
    p.add_argument(
        "--publish", action="append", default=[], metavar="udp://HOST:PORT", help="send the datagrams here (repeatable)"
    )
    p.add_argument(
        "--out", default="live_tracks.csv", help="tracks csv (default live_tracks.csv); a .summary.json beside it"
    )
    p.add_argument("--record", default=None, metavar="DIR", help="also write DIR/frames.mp4 and DIR/poses.jsonl")
    p.add_argument("--max-frames", type=int, default=None, help="stop after this many tracked frames")
    p.add_argument("--max-seconds", type=positive_float, default=None, help="stop after this many seconds")
    p.add_argument("--fast", action="store_true", help="a video file as fast as it decodes, not at its frame rate")
    _live_args(p)
    p.set_defaults(func=run_live)

    p = subparsers.add_parser(
        "calibrate",
        help="write calib.json: the homography from pool metres to pixels",
        description="From the four pool corners in pixels (--corners, in the order pool (0,0), (W,0), (W,H), (0,H): "
        "x along the long side, y along the short one), or found in a frame (--frame: the water's outline "
        "pushed out by our pool's wall band), or by default our camera model.",
    )
    p.add_argument("--out", default="calib.json")
    p.add_argument("--corners", default=None, metavar="'x0,y0 x1,y1 x2,y2 x3,y3'", help="the pool's corners in px")
    p.add_argument("--frame", default=None, metavar="IMAGE", help="find the corners in this frame")
    p.add_argument("--pool-m", type=positive_float, nargs=2, default=(3.0, 2.0), metavar=("W", "H"))
    p.add_argument(
        "--image-wh", type=int, nargs=2, default=None, metavar=("W", "H"), help="the frames' size (recorded)"
    )
    p.set_defaults(func=run_calibrate)

    p = subparsers.add_parser("sim", help="the simulator as a stand-in pool: serve", description="The simulator.")
    sub = p.add_subparsers(dest="sim_cmd", metavar="WHAT", required=True)
    q = sub.add_parser(
        "serve",
        help="MJPEG over HTTP at 25 fps from the simulator, robot commands over UDP",
        description="A stand-in pool: the simulator swims the robots, the renderer draws every 40 ms period's frame "
        "and serves it as MJPEG over HTTP (http://HOST:PORT/stream.mjpg, what many IP cameras do); robot commands "
        "arrive as JSON over UDP ({'robots': [{'id', 'freq_hz', 'offset_rad'}]}: tail-beat frequency and turning "
        "offset) and apply for the next period (a robot without a new command keeps its last). When ready it "
        "prints 'serving http://..., commands udp://...'. Ctrl-C (or --duration-s) ends it with a summary.",
    )
    q.add_argument("--robots", type=int, default=3)
    q.add_argument("--port", type=int, default=8080, help="HTTP port (0: a free one)")
    q.add_argument("--command-port", type=int, default=0, help="UDP command port (default 0: a free one)")
    q.add_argument("--host", default="127.0.0.1")
    q.add_argument(
        "--noise",
        default="none",
        choices=["none", "full"],
        help="the formation task's physics noise: none, or full (currents, speed/turn noise, 1-3 periods of "
        "actuation delay, a +-10 %% speed spread)",
    )
    q.add_argument("--seed", type=int, default=0, help="start positions, noise and the scene's look")
    q.add_argument("--fps", type=positive_float, default=25.0, help="frame rate = control rate (default 25)")
    q.add_argument("--quality", type=int, default=85, help="JPEG quality (default 85)")
    q.add_argument("--duration-s", type=positive_float, default=None, help="stop after this long")
    q.add_argument("--truth", default=None, metavar="FILE.jsonl", help="write the true poses and errors per frame")
    q.add_argument("--quiet", action="store_true")
    q.add_argument("--json", action="store_true", help="print the summary as one JSON object")
    q.set_defaults(func=run_sim_serve)


def add_formation_run_parser(sub) -> argparse.ArgumentParser:
    """`formation run` on the formation command's subparsers."""
    q = sub.add_parser(
        "run",
        help="closed loop over sockets: live poses -> controller -> a command datagram per period",
        description="Tracks the stream SOURCE live (as `fishjax live`), ties tracked identities to robot ids by a "
        "short identification manoeuvre (each robot turns by its own offset for --identify-s), then every "
        "control period runs the controller on the tracked poses and sends one UDP datagram "
        "{'t', 'period', 'frame', 'formation', 'robots': [{'id', 'freq_hz', 'offset_rad'}]} to --commands. "
        "The schedule is the formation evaluation's: equilateral (--first-s), isosceles right and 30-60-90 "
        "(--next-s each). A lab replaces the two URLs with its camera and its radio bridge.",
    )
    q.add_argument("--source", required=True, help="the camera stream (e.g. http://127.0.0.1:8080/stream.mjpg)")
    q.add_argument("--commands", required=True, metavar="udp://HOST:PORT", help="where the command datagrams go")
    q.add_argument("--controller", default="baseline", choices=["policy", "baseline"])
    q.add_argument("--weights", default=None, help="policy weights (default: bundled)")
    q.add_argument("--safety", action="store_true", help="pass the commands through the predictive safety layer")
    q.add_argument("--robots", type=int, default=3)
    q.add_argument("--calib", default="default", metavar="calib.json|default", help="pixels -> pool metres")
    q.add_argument("--first-s", type=positive_float, default=40.0, help="first (equilateral) phase length, s")
    q.add_argument("--next-s", type=positive_float, default=25.0, help="length of each later phase, s")
    q.add_argument(
        "--identify-s", type=float, default=1.6, help="identification manoeuvre, s (0: tracker ids = robot ids)"
    )
    q.add_argument("--out", default=None, metavar="RUN.json", help="write the summary and the per-period log")
    q.add_argument(
        "--publish", action="append", default=[], metavar="udp://HOST:PORT", help="also send the pose datagrams"
    )
    q.add_argument("--checkpoint", default=None, help="TAB weights (default: bundled)")
    q.add_argument("--quiet", action="store_true")
    q.add_argument("--json", action="store_true")
    q.set_defaults(func=run_formation_run)
    return q
