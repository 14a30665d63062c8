"""The simulator as a stand-in pool (`fishjax sim serve`): frames out as MJPEG over HTTP, commands in over UDP.

Every period (1 / fps, 40 ms at 25 fps, the control period) the pool applies the newest command of each
robot, steps the simulator (the formation task's physics: `formation.physics.step`, its noise presets
`formation.types.make_params(noise)`: currents, speed and turn noise, 1-3 periods of actuation delay, a
per-robot speed spread), renders the frame (`fishjax.render.scene`, our camera model) and hands its JPEG
to every HTTP client of /stream.mjpg (multipart/x-mixed-replace; each part carries X-Frame: its index
and X-Time: unix s when it was sent).  /frame.jpg is the newest frame alone.

Commands, one JSON datagram per control period:

    {"robots": [{"id": 0, "freq_hz": 1.6, "offset_rad": -0.1}, ...],     tail-beat Hz, turning offset rad
     "frame": 1234, "period": 57, "formation": "equilateral"}            optional

`frame` (the stream frame the command was computed from) gives the frame -> command latency;
`formation` names what the controller holds, so the pool (which knows the truth) scores it: the true
radius and gap errors per frame (`--truth`) and per phase in the summary.  A robot keeps its last
command while no new one comes (a radio bridge does the same); before the first, robots rest.
Fault injection for tests: {"control": "stall", "seconds": 2} stops the stream (the pool swims on),
{"control": "corrupt", "frames": 1} sends parts that are not JPEGs.
"""

from __future__ import annotations

import collections
import json
import socket
import sys
import threading
import time
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer

import numpy as np

BOUNDARY = "fishjaxframe"


class FrameHub:
    """The newest JPEG and its index, handed to any number of HTTP client threads."""

    def __init__(self):
        self.cond = threading.Condition()
        self.seq = -1
        self.jpeg = b""
        self.t_sent = 0.0
        self.closed = False
        self.clients = 0
        self.connections = 0

    def put(self, seq: int, jpeg: bytes):
        with self.cond:
            self.seq, self.jpeg, self.t_sent = seq, jpeg, time.time()
            self.cond.notify_all()

    def wait(self, after: int, timeout_s: float):
        with self.cond:
            self.cond.wait_for(lambda: self.seq > after or self.closed, timeout_s)
            return self.seq, self.jpeg

    def close(self):
        with self.cond:
            self.closed = True
            self.cond.notify_all()


def _handler(hub: FrameHub):
    class Handler(BaseHTTPRequestHandler):
        protocol_version = "HTTP/1.0"

        def log_message(self, *a):  # no access log on stderr
            pass

        def do_GET(self):
            if self.path.startswith("/frame.jpg"):
                _, jpeg = hub.wait(-1, 5.0)
                self.send_response(200)
                self.send_header("Content-Type", "image/jpeg")
                self.send_header("Content-Length", str(len(jpeg)))
                self.end_headers()
                self.wfile.write(jpeg)
                return
            if not self.path.startswith("/stream.mjpg"):
                self.send_error(404, "try /stream.mjpg or /frame.jpg")
                return
            self.send_response(200)
            self.send_header("Content-Type", f"multipart/x-mixed-replace; boundary={BOUNDARY}")
            self.send_header("Cache-Control", "no-cache")
            self.end_headers()
            with hub.cond:
                hub.clients += 1
                hub.connections += 1
            last = hub.seq - 1 if hub.seq >= 0 else -1  # start with the newest frame
            try:
                while not hub.closed:
                    seq, jpeg = hub.wait(last, 1.0)
                    if seq <= last:
                        continue  # a stall: keep the connection, send nothing
                    last = seq
                    head = (
                        f"--{BOUNDARY}\r\nContent-Type: image/jpeg\r\nContent-Length: {len(jpeg)}\r\n"
                        f"X-Frame: {seq}\r\nX-Time: {time.time():.6f}\r\n\r\n"
                    ).encode()
                    self.wfile.write(head + jpeg + b"\r\n")
                    self.wfile.flush()
            except (BrokenPipeError, ConnectionResetError, OSError):
                pass
            finally:
                with hub.cond:
                    hub.clients -= 1

    return Handler


class Commands:
    """The UDP command port: the newest command per robot, and what arrived when."""

    def __init__(self, host: str, port: int, n_robots: int):
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind((host, port))
        self.sock.settimeout(0.2)
        self.port = self.sock.getsockname()[1]
        self.n = n_robots
        self.lock = threading.Lock()
        self.freq = np.zeros(n_robots)  # before any command: at rest
        self.offset = np.zeros(n_robots)
        self.formation = None
        self.received = 0
        self.bad = 0
        self.arrivals = collections.deque(maxlen=100000)  # (arrival unix s, frame or None)
        self.fresh: list[float] = []  # arrival unix s of the commands the pool has not yet applied
        self.stall_until = 0.0
        self.corrupt_frames = 0
        self.stalls_injected = 0
        self.corrupt_injected = 0
        self._stop = threading.Event()
        self.thread = threading.Thread(target=self._run, name="pool-commands", daemon=True)
        self.thread.start()

    def _run(self):
        while not self._stop.is_set():
            try:
                data, _ = self.sock.recvfrom(65536)
            except TimeoutError:
                continue
            except OSError:
                break
            t = time.time()
            try:
                msg = json.loads(data)
                self._apply(msg, t)
            except (ValueError, TypeError, KeyError, IndexError):
                self.bad += 1

    def _apply(self, msg: dict, t: float):
        if "control" in msg:
            with self.lock:
                if msg["control"] == "stall":
                    self.stall_until = t + float(msg.get("seconds", 2.0))
                    self.stalls_injected += 1
                elif msg["control"] == "corrupt":
                    self.corrupt_frames += int(msg.get("frames", 1))
                else:
                    raise ValueError(msg["control"])
            return
        robots = msg["robots"]
        with self.lock:
            for r in robots:
                i = int(r["id"])
                if not 0 <= i < self.n:
                    raise IndexError(i)
                self.freq[i] = float(r["freq_hz"])
                self.offset[i] = float(r["offset_rad"])
            if "formation" in msg:
                self.formation = msg["formation"]
            self.received += 1
            self.arrivals.append((t, msg.get("frame")))
            self.fresh.append(t)

    def newest(self):
        with self.lock:
            return self.freq.copy(), self.offset.copy(), self.formation

    def close(self):
        self._stop.set()
        self.thread.join(timeout=1.0)
        self.sock.close()


def make_pool(n_robots: int, noise: str, seed: int):
    """(params, init state, step): the jitted period of the stand-in pool.

    step(key, world, act_hist (4, R, 2) commanded (freq Hz, offset rad) newest first, delay, gain (R,))
    -> (world, contact (R,), geometry dict in metres for the renderer, pose (R, 3) true x, y, heading)."""
    import jax
    import jax.numpy as jnp

    from fishjax.formation import physics
    from fishjax.formation.actions import AMP_RAD, OFFSET_MAX_RAD
    from fishjax.formation.generator import separated_start
    from fishjax.formation.types import make_params
    from fishjax.render.geometry import geometry_m
    from fishjax.sim import world

    params = make_params(noise, n_robots=n_robots)
    key = jax.random.key(seed)
    key_start, key_delay, key_gain, key_run = jax.random.split(key, 4)
    ws, _ = jax.jit(separated_start)(key_start, params)
    delay = int(jax.random.randint(key_delay, (), params.delay_min, params.delay_max + 1))
    gain = 1.0 + params.speed_spread * jax.random.uniform(key_gain, (n_robots,), minval=-1.0, maxval=1.0)

    @jax.jit
    def step(key, ws, act_hist, delay, gain):
        applied = act_hist[delay]  # (R, 2) what reaches the fins after the radio / CPG delay
        freq = jnp.clip(applied[:, 0], 0.0, 2.5)
        offset = jnp.clip(applied[:, 1], -OFFSET_MAX_RAD, OFFSET_MAX_RAD)
        sim_action = jnp.stack([freq, AMP_RAD * gain, offset], -1)
        z = jax.random.normal(key, (2 + 3 * n_robots,))
        ws, contact = physics.step(z, ws, sim_action, params.world)
        p, h, q = world.pose(ws, params.world)
        return ws, contact, geometry_m(p, h, q), jnp.concatenate([ws.pos, ws.heading[:, None]], -1)

    return params, dict(world=ws, delay=delay, gain=gain, key=key_run), step


def true_errors_fn(params):
    """(pose (R, 3), formation index) -> (radius error (R,) m, gap-ahead error (R,) rad) against the
    best-fitting gap sequence of the formation (as `formation.reward.errors`)."""
    import jax
    import jax.numpy as jnp

    from fishjax.formation.geometry import circle_geometry, gap_errors
    from fishjax.formation.types import gap_candidates

    cand_all = jnp.asarray(gap_candidates(params.n_robots))

    @jax.jit
    def errors(pose, f):
        geo = circle_geometry(pose, params)
        err = gap_errors(geo, cand_all[f])
        return geo["rho"] - params.radius_m, err[jnp.argmin(jnp.sum(err**2, 1))]

    return errors


def phase_rows(rec: list[dict], dt_s: float, settle_s: float = 5.0, band_m=0.02, band_deg=2.0) -> list[dict]:
    """Per commanded formation phase (consecutive frames with the same `formation`): the worst robot's
    RMS radius (m) and gap (deg) error over the phase's last settle_s, the time from the phase's start
    after which every robot stays within band_m and band_deg (converge_s; the phase length if never),
    and robot contact onsets."""
    rows = []
    i = 0
    while i < len(rec):
        f = rec[i]["formation"]
        j = i
        while j < len(rec) and rec[j]["formation"] == f:
            j += 1
        seg = rec[i:j]
        i = j
        if f is None or "radius_err_m" not in seg[0]:
            continue
        er = np.array([r["radius_err_m"] for r in seg])  # (T, R)
        eg = np.rad2deg(np.array([r["gap_err_rad"] for r in seg]))
        n_settle = max(1, int(round(settle_s / dt_s)))
        ok = (np.abs(er).max(1) <= band_m) & (np.abs(eg).max(1) <= band_deg)
        bad = np.nonzero(~ok)[0]
        conv = (bad[-1] + 1) * dt_s if len(bad) else 0.0
        contact = np.array([r["contact"] for r in seg], bool)
        onsets = contact & ~np.concatenate([np.zeros_like(contact[:1]), contact[:-1]])
        rows.append(
            dict(
                formation=f,
                phase_s=round(len(seg) * dt_s, 2),
                radius_rmse_m=float(np.sqrt((er[-n_settle:] ** 2).mean(0)).max()),
                gap_rmse_deg=float(np.sqrt((eg[-n_settle:] ** 2).mean(0)).max()),
                converge_s=round(float(conv), 2),
                converged=bool(len(bad) == 0 or bad[-1] < len(seg) - 1),
                collisions=int(onsets.sum()),
            )
        )
    return rows


def serve(
    robots: int = 3,
    port: int = 8080,
    command_port: int = 0,
    host: str = "127.0.0.1",
    noise: str = "none",
    seed: int = 0,
    fps: float = 25.0,
    duration_s: float | None = None,
    truth=None,
    quality: int = 85,
    quiet: bool = False,
    ready=None,
    stop: threading.Event | None = None,
) -> dict:
    """Run the stand-in pool until Ctrl-C, duration_s or `stop` is set; returns the summary.
    ready(http_url, command_url) is called once serving (default: print the 'serving ...' line)."""
    import cv2
    import jax
    import jax.numpy as jnp

    from fishjax.formation.types import FORMATIONS, HIST
    from fishjax.render import scene as sc
    from fishjax.render.camera import Camera
    from fishjax.runtime import stop_requested

    if robots < 1:
        raise ValueError(f"--robots must be >= 1, got {robots}")
    params, st, step = make_pool(robots, noise, seed)
    errors = true_errors_fn(params) if robots == 3 else None
    scene = sc.make_scene(np.random.default_rng(seed), robots, camera=Camera())
    alive = np.ones(robots, bool)
    ws, key = st["world"], st["key"]
    act_hist = jnp.zeros((HIST, robots, 2))
    # compile before serving: the first frames must not be late
    out = step(key, ws, act_hist, st["delay"], st["gain"])
    jax.block_until_ready(out)
    if errors is not None:
        jax.block_until_ready(errors(out[3], 0))

    hub = FrameHub()
    server = ThreadingHTTPServer((host, port), _handler(hub))
    server.daemon_threads = True
    threading.Thread(target=server.serve_forever, name="pool-http", daemon=True).start()
    cmd = Commands(host, command_port, robots)
    http_url = f"http://{host}:{server.server_address[1]}/stream.mjpg"
    cmd_url = f"udp://{host}:{cmd.port}"
    (ready or (lambda h, c: print(f"serving {h}, commands {c}", flush=True)))(http_url, cmd_url)

    period = 1.0 / fps
    stop = stop or threading.Event()
    # line by line, so it can be read while serving
    truth_file = open(truth, "w", buffering=1) if truth else None  # noqa: SIM115  (closed below)
    times = {k: [] for k in ("step", "render", "encode", "total")}
    rec = []
    sent_at = []  # per frame: unix s it was handed to the clients (NaN: held back by a stall)
    late = 0
    cmd_periods = []  # the periods a new command arrived in
    t0 = time.perf_counter()
    k = 0
    interrupted = False
    try:
        while not stop.is_set():
            if duration_s is not None and k * period >= duration_s:
                break
            if stop_requested():  # a Ctrl-C Python dropped (it landed in a gc callback)
                interrupted = True
                break
            deadline = t0 + k * period
            now = time.perf_counter()
            if deadline > now:
                time.sleep(deadline - now)
            elif now - deadline > period:
                late += 1
            # the commands that came during the last period apply for this one
            freq, offset, formation = cmd.newest()
            with cmd.lock:
                fresh, cmd.fresh = cmd.fresh, []
            if fresh:
                cmd_periods.append(k)
            ta = time.perf_counter()
            act = jnp.asarray(np.stack([freq, offset], -1), jnp.float32)
            act_hist = jnp.concatenate([act[None], act_hist[:-1]], 0)
            key, key_step = jax.random.split(key)
            ws, contact, geom, pose = step(key_step, ws, act_hist, st["delay"], st["gain"])
            geom = {g: np.asarray(v) for g, v in geom.items()}
            tb = time.perf_counter()
            img = sc.water(scene, k)
            sc.draw_robots(img, scene, sc.to_pixels(geom, scene.camera, alive))
            img = sc.finish(img, scene, k)
            tc = time.perf_counter()
            with cmd.lock:
                stalled = time.time() < cmd.stall_until
                corrupt = cmd.corrupt_frames > 0 and not stalled
                if corrupt:
                    cmd.corrupt_frames -= 1
                    cmd.corrupt_injected += 1
            if corrupt:
                jpeg = np.random.default_rng(k).integers(0, 256, 4000, dtype=np.uint8).tobytes()
            else:
                jpeg = cv2.imencode(".jpg", img, [cv2.IMWRITE_JPEG_QUALITY, quality])[1].tobytes()
            td = time.perf_counter()
            if not stalled:
                hub.put(k, jpeg)
            sent_at.append(float("nan") if stalled else time.time())
            times["step"].append(tb - ta)
            times["render"].append(tc - tb)
            times["encode"].append(td - tc)
            times["total"].append(td - ta)
            pose_np = np.asarray(pose)
            r = dict(
                frame=k,
                t=round(time.time(), 6),
                formation=formation,
                arrivals=[round(t, 4) for t in fresh],  # unix s of the commands applied from this period on
                contact=np.asarray(contact).tolist(),
            )
            fi = FORMATIONS.index(formation) if formation in FORMATIONS else None
            if errors is not None and fi is not None:
                e_r, e_g = errors(pose, fi)
                r["radius_err_m"] = np.asarray(e_r).round(5).tolist()
                r["gap_err_rad"] = np.asarray(e_g).round(5).tolist()
            rec.append(r)
            if truth_file is not None:
                truth_file.write(json.dumps(dict(r, pose=pose_np.round(5).tolist(), sent=not stalled)) + "\n")
            k += 1
    except KeyboardInterrupt:
        interrupted = True
    finally:
        wall = time.perf_counter() - t0
        hub.close()
        server.shutdown()
        server.server_close()
        cmd.close()
        if truth_file is not None:
            truth_file.close()
    lat = [1e3 * (t - sent_at[f]) for t, f in cmd.arrivals if isinstance(f, int) and 0 <= f < len(sent_at)]
    lat = [v for v in lat if v == v]
    # between the first and the last command (a controller that stopped is not a missing command)
    span = cmd_periods[-1] - cmd_periods[0] + 1 if cmd_periods else 0
    gaps = np.diff(cmd_periods) if len(cmd_periods) > 1 else np.zeros(0, int)
    intervals_ms = 1e3 * np.diff([t for t, _ in cmd.arrivals])  # between consecutive commands
    med = lambda v: round(float(np.median(v)), 3) if len(v) else None  # noqa: E731
    p90 = lambda v: round(float(np.percentile(v, 90)), 3) if len(v) else None  # noqa: E731
    skip = min(25, len(times["total"]) // 2)  # the first second warms caches
    summary = dict(
        robots=robots,
        noise=noise,
        seed=seed,
        frames=k,
        wall_s=round(wall, 2),
        fps=round(k / max(wall, 1e-9), 2),
        late_frames=late,
        step_ms_median=med(1e3 * np.asarray(times["step"][skip:])),
        render_ms_median=med(1e3 * np.asarray(times["render"][skip:])),
        encode_ms_median=med(1e3 * np.asarray(times["encode"][skip:])),
        period_work_ms_median=med(1e3 * np.asarray(times["total"][skip:])),
        period_work_ms_p90=p90(1e3 * np.asarray(times["total"][skip:])),
        commands=cmd.received,
        bad_commands=cmd.bad,
        command_span_periods=span,
        periods_with_command_frac=round(len(cmd_periods) / max(span, 1), 4),
        longest_command_gap_periods=int(gaps.max()) if len(gaps) else None,
        command_interval_ms_median=med(intervals_ms),
        command_interval_ms_p99=round(float(np.percentile(intervals_ms, 99)), 3) if len(intervals_ms) else None,
        frame_to_command_ms_median=med(lat),
        frame_to_command_ms_p90=p90(lat),
        stalls_injected=cmd.stalls_injected,
        corrupt_injected=cmd.corrupt_injected,
        http_connections=hub.connections,
        phases=phase_rows(rec, period),
        interrupted=interrupted,
    )
    if not quiet:
        print(f"sim serve: stopped after {k} frames", file=sys.stderr)
    return summary
