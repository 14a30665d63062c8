"""Live use measured across process boundaries (issue 29's targets), each command in its own process.

    python experiments/live/over_sockets.py live --robots 5 --seconds 60
    python experiments/live/over_sockets.py formation --noise none --seeds 0 1 2 3
    python experiments/live/over_sockets.py formation --noise full --seeds 0 1 2 3 --first-s 30 --next-s 15
    python experiments/live/over_sockets.py formation --noise none --seeds 0 1 --controller policy [--safety]

`live`: `fishjax sim serve --robots N` (each robot told once to swim a circle of its own) and `fishjax live
URL --robots N` on it for --seconds; prints the live summary (capture-to-publish latency, poses per second, drops).  ~1.5 min.
`formation`: per seed, `fishjax sim serve --noise X --seed S` and `fishjax formation run` against it
(identification, then the schedule: --first-s equilateral, --next-s each of isosceles right and 30-60-90);
prints, per seed and phase, the pool's own truth (true poses, not the tracked ones): the worst robot's RMS
radius (cm) and gap (deg) error over the phase's last 5 s, the time after which every robot stays within
2 cm and 2 deg, and the loop's counts (commands, held periods, latency).  ~2 min per seed at 40/25/25 s.
The figures measured on this machine, with the load beside them, are in the README ("Live, closed-loop use");
what these commands printed is in experiments/live/results/ (the formation runs' per-period logs stay in
--workdir).
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]


def _fishjax(*args, **kw):
    env = dict(os.environ, PYTHONPATH=os.pathsep.join([str(ROOT), os.environ.get("PYTHONPATH", "")]))
    cmd = [sys.executable, "-m", "fishjax.cli", *map(str, args)]
    return subprocess.Popen(cmd, stdout=subprocess.PIPE, text=True, env=env, **kw)


def _serve(*args):
    """sim serve in a subprocess -> (process, stream URL, command URL)."""
    p = _fishjax("sim", "serve", "--port", 0, "--json", "--quiet", *args)
    line = p.stdout.readline()  # 'serving http://..., commands udp://...'
    if not line.startswith("serving "):
        p.kill()
        raise RuntimeError(f"sim serve: {line!r}")
    return p, line.split()[1].rstrip(","), line.split()[3]


def _stop(p) -> dict:
    p.send_signal(signal.SIGTERM)  # as Ctrl-C (sim serve turns it into one): the summary is printed
    out, _ = p.communicate(timeout=60)
    return json.loads(out.strip().splitlines()[-1])


def live(args) -> dict:
    from fishjax.realtime.publish import UdpPublisher

    pool, url, cmd = _serve("--robots", args.robots, "--seed", args.seed)
    radio = UdpPublisher([cmd])  # the robots swim (each keeps its last command): circles of their own sizes
    radio.send(dict(robots=[dict(id=i, freq_hz=1.3, offset_rad=0.1 + 0.05 * i) for i in range(args.robots)]))
    radio.close()
    try:
        lv = _fishjax(
            "live",
            url,
            "--robots",
            args.robots,
            "--calib",
            "default",
            "--max-seconds",
            args.seconds,
            "--out",
            Path(args.workdir) / "live.csv",
            "--json",
            "--quiet",
        )
        s = json.loads(lv.communicate()[0].strip().splitlines()[-1])
    finally:
        ps = _stop(pool)
    keys = ("frames_captured", "frames_tracked", "dropped", "dropped_frac", "latency_ms_median", "latency_ms_p90")
    keys += ("track_ms_median", "poses_per_s", "compile_s", "identities", "lost_events")
    return dict(
        robots=args.robots,
        seconds=args.seconds,
        load_avg=os.getloadavg(),
        live={k: s[k] for k in keys},
        pool=dict(fps=ps["fps"], late_frames=ps["late_frames"], render_ms_median=ps["render_ms_median"]),
    )


def formation(args) -> dict:
    rows = []
    for seed in args.seeds:
        pool, url, cmd = _serve("--robots", 3, "--seed", seed, "--noise", args.noise)
        try:
            out = Path(args.workdir) / f"run_{args.noise}_{seed}.json"
            run_args = ["formation", "run", "--source", url, "--commands", cmd, "--controller", args.controller]
            run_args += ["--first-s", args.first_s, "--next-s", args.next_s, "--out", out, "--json", "--quiet"]
            run_args += ["--safety"] if args.safety else []
            s = json.loads(_fishjax(*run_args).communicate()[0].strip().splitlines()[-1])
            time.sleep(0.5)
        finally:
            ps = _stop(pool)
        lv = s["live"]
        rows.append(
            dict(
                seed=seed,
                phases=[
                    dict(
                        formation=ph["formation"],
                        radius_cm=round(100 * ph["radius_rmse_m"], 2),
                        gap_deg=round(ph["gap_rmse_deg"], 2),
                        converge_s=ph["converge_s"],
                        converged=ph["converged"],
                        collisions=ph["collisions"],
                    )
                    for ph in ps["phases"]
                ],
                periods=s["periods"],
                held_periods=s["held_periods"],
                missed_periods=s["missed_periods"],
                commands=ps["commands"],
                command_interval_ms_median=ps["command_interval_ms_median"],
                command_interval_ms_p99=ps["command_interval_ms_p99"],
                frame_to_command_ms_median=ps["frame_to_command_ms_median"],
                latency_ms_median=lv["latency_ms_median"],
                poses_per_s=lv["poses_per_s"],
                dropped_frac=lv["dropped_frac"],
                id_map=s["id_map"],
            )
        )
        print(json.dumps(rows[-1]), file=sys.stderr, flush=True)
    mean = {}
    for i, ph in enumerate(rows[0]["phases"]):
        sel = [r["phases"][i] for r in rows if len(r["phases"]) > i]
        mean[ph["formation"]] = dict(
            radius_cm=round(sum(p["radius_cm"] for p in sel) / len(sel), 2),
            gap_deg=round(sum(p["gap_deg"] for p in sel) / len(sel), 2),
            converge_s_max=max(p["converge_s"] for p in sel),
            converged=sum(p["converged"] for p in sel),
        )
    return dict(
        noise=args.noise,
        controller=args.controller,
        safety=args.safety,
        schedule_s=[args.first_s, args.next_s, args.next_s],
        load_avg=os.getloadavg(),
        mean=mean,
        runs=rows,
    )


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    sub = ap.add_subparsers(dest="what", required=True)
    a = sub.add_parser("live")
    a.add_argument("--robots", type=int, default=5)
    a.add_argument("--seconds", type=float, default=60.0)
    a.add_argument("--seed", type=int, default=0)
    b = sub.add_parser("formation")
    b.add_argument("--noise", default="none", choices=["none", "full"])
    b.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2, 3])
    b.add_argument("--controller", default="baseline", choices=["baseline", "policy"])
    b.add_argument("--safety", action="store_true", help="formation run --safety (the predictive safety layer)")
    b.add_argument("--first-s", type=float, default=40.0)
    b.add_argument("--next-s", type=float, default=25.0)
    for p in (a, b):
        p.add_argument("--workdir", default="/tmp/fishjax_over_sockets", help="run logs (not part of the repo)")
    args = ap.parse_args(argv)
    Path(args.workdir).mkdir(parents=True, exist_ok=True)
    print(json.dumps(live(args) if args.what == "live" else formation(args)))
    return 0


if __name__ == "__main__":
    sys.exit(main())
