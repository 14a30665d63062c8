"""fishjax.realtime (issue 29): calibration, the publisher, the capture thread, and the closed loop over
real sockets: `sim serve` in a subprocess, `formation run` (the library call behind it) against it.

The socket tests share one bundled tracker and one stand-in pool (module fixtures, ~25 s together
with the compile cache warm); each run is a few seconds of wall clock.
"""

from __future__ import annotations

import json
import os
import queue
import signal
import subprocess
import sys
import threading
import time
from http.server import ThreadingHTTPServer
from pathlib import Path

import numpy as np
import pytest

import fishjax

ROOT = Path(fishjax.__file__).resolve().parents[1]
# One worker runs this module: its tests share one stand-in pool, and the last reads the pool's account of them.
pytestmark = pytest.mark.xdist_group("realtime_pool")


# ---------------------------------------------------------------------------------------------
# calibration: a round trip on synthetic frames, where the true metres are known
# ---------------------------------------------------------------------------------------------
def _pool_frame(seed: int = 0):
    """A rendered 752x480 frame of the empty pool through our camera model (water, wall, divider, stamp)."""
    from fishjax.render import scene as sc
    from fishjax.render.camera import Camera

    scene = sc.make_scene(np.random.default_rng(seed), 3, camera=Camera())
    return sc.finish(sc.water(scene, 0), scene, 0)


def _grid_m(margin=0.1, n=7):
    xs, ys = np.meshgrid(np.linspace(margin, 3.0 - margin, n), np.linspace(margin, 2.0 - margin, n))
    return np.stack([xs.ravel(), ys.ravel()], -1)  # (n * n, 2) pool metres


def test_default_calibration_is_the_camera_model():
    from fishjax.realtime.calib import Calibration
    from fishjax.render.camera import Camera

    cal, cam = Calibration.default(), Camera()
    m = _grid_m(0.0)
    np.testing.assert_allclose(cal.to_px(m), cam.to_px(m), atol=1e-6)
    np.testing.assert_allclose(cal.to_m(cal.to_px(m)), m, atol=1e-9)
    assert cal.image_wh == (752, 480) and abs(cal.px_per_m() - cam.px_per_m) < 1e-3


def test_calibration_round_trip_on_synthetic_frames(tmp_path):
    """Corners found in a rendered frame, straight above and tilted by a known homography: pixels -> metres
    back to the true metres within 1 cm everywhere in the pool (a robot is 44 cm long), through calib.json."""
    import cv2

    from fishjax.realtime.calib import Calibration, find_corners

    img = _pool_frame()
    truth = Calibration.default()
    # a camera tilted along the pool's long side: the far end looks ~12 % shorter
    src = np.float32([[0, 0], [752, 0], [752, 480], [0, 480]])
    dst = np.float32([[30, 20], [722, 45], [740, 450], [12, 470]])
    tilt = cv2.getPerspectiveTransform(src, dst).astype(np.float64)
    tilted = cv2.warpPerspective(img, tilt, (752, 480), borderValue=(40, 40, 40))
    tilted_truth = Calibration(tilt @ truth.h_m_to_px, truth.pool_wh_m, (752, 480), "test")
    m = _grid_m()
    for frame, true_cal in ((img, truth), (tilted, tilted_truth)):
        cal = Calibration.from_corners(find_corners(frame), image_wh=(752, 480))
        back = Calibration.load(cal.save(tmp_path / "calib.json"))
        err_m = np.linalg.norm(back.to_m(true_cal.to_px(m)) - m, axis=-1)
        assert err_m.max() < 0.01, err_m.max()
        corner_px = np.linalg.norm(back.corners_px() - true_cal.corners_px(), axis=-1)
        assert corner_px.max() < 4.0, corner_px


def test_calibrate_command(tmp_path, capsys):
    """`fishjax calibrate`: --corners in the documented order, --frame, the default; a twisted corner order
    and a file that is not a calibration are errors (exit 2), not a wrong homography."""
    import cv2

    from fishjax.cli import main
    from fishjax.realtime.calib import Calibration

    truth = Calibration.default()
    corners = " ".join(f"{x:.3f},{y:.3f}" for x, y in truth.corners_px())
    assert main(["calibrate", "--corners", corners, "--out", str(tmp_path / "c.json")]) == 0
    cal = Calibration.load(tmp_path / "c.json")
    np.testing.assert_allclose(cal.to_m(truth.to_px(_grid_m())), _grid_m(), atol=1e-6)
    cv2.imwrite(str(tmp_path / "frame.png"), _pool_frame(1))
    assert main(["calibrate", "--frame", str(tmp_path / "frame.png"), "--out", str(tmp_path / "f.json")]) == 0
    assert np.abs(Calibration.load(tmp_path / "f.json").to_m(truth.to_px(_grid_m())) - _grid_m()).max() < 0.01
    assert main(["calibrate", "--out", str(tmp_path / "d.json")]) == 0
    assert json.loads((tmp_path / "d.json").read_text())["source"] == "camera_model"
    twisted = " ".join(f"{x:.3f},{y:.3f}" for x, y in truth.corners_px()[[0, 2, 1, 3]])
    capsys.readouterr()
    assert main(["calibrate", "--corners", twisted, "--out", str(tmp_path / "t.json")]) == 2
    assert "order" in capsys.readouterr().err
    (tmp_path / "bad.json").write_text('{"homography_m_to_px": [[1, 0], [0, 1]]}')
    with pytest.raises(ValueError):
        Calibration.load(tmp_path / "bad.json")


# ---------------------------------------------------------------------------------------------
# the publisher and the capture thread (no network model: plumbing with known answers)
# ---------------------------------------------------------------------------------------------
def test_publisher_counts_a_receiver_that_went_away():
    from fishjax.realtime.publish import UdpPublisher, UdpReceiver, encode

    rx = UdpReceiver()
    pub = UdpPublisher([rx.url])
    pub.send({"x": float("nan"), "y": [1.5]})
    msg, _ = rx.recv(1.0)
    assert msg == {"x": None, "y": [1.5]} and encode({"a": float("inf")}) == b'{"a":null}'
    port = rx.port
    rx.close()
    t0 = time.perf_counter()
    for _ in range(50):
        pub.send({"n": 1})
        time.sleep(0.002)
    assert time.perf_counter() - t0 < 1.0  # nothing waits for the receiver
    assert pub.stats["receiver_gone"] == 1 and pub.stats["send_errors"] >= 10
    rx2 = UdpReceiver(port=port)  # it comes back: the datagrams reach it again
    for _ in range(30):
        pub.send({"n": 2})
    assert rx2.recv(1.0)[0] == {"n": 2} and pub.stats["receiver_gone"] == 1
    rx2.close()
    pub.close()


@pytest.fixture
def mjpeg_server():
    """An MJPEG server (the pool's handler) fed by the test: (url, put(seq, jpeg))."""
    from fishjax.realtime.pool import FrameHub, _handler

    hub = FrameHub()
    server = ThreadingHTTPServer(("127.0.0.1", 0), _handler(hub))
    server.daemon_threads = True
    threading.Thread(target=server.serve_forever, daemon=True).start()
    yield f"http://127.0.0.1:{server.server_address[1]}/stream.mjpg", hub.put
    hub.close()
    server.shutdown()
    server.server_close()


def test_capture_keeps_the_newest_frame_counts_drops_and_survives_stall_and_corrupt_frame(mjpeg_server):
    """Frames the consumer had no time for are dropped (counted, never queued); a 1.5 s stall is one
    stall, the stream reopened; a part that is not a JPEG is one corrupt frame; the stream then goes on."""
    import cv2

    from fishjax.realtime.capture import Capture

    url, put = mjpeg_server
    jpegs = [cv2.imencode(".jpg", np.full((48, 64, 3), 10 * i, np.uint8))[1].tobytes() for i in range(20)]
    phase = {"stall": False, "corrupt": False, "stop": False}

    def feed():
        k = 0
        while not phase["stop"]:
            if not phase["stall"]:
                put(k, b"not a jpeg" * 50 if phase["corrupt"] else jpegs[k % 20])
                phase["corrupt"] = False
                k += 1
            time.sleep(0.01)  # 100 fps

    threading.Thread(target=feed, daemon=True).start()
    cap = Capture(url, stall_s=0.5).start()
    try:
        got = []
        t_end = time.monotonic() + 1.0
        while time.monotonic() < t_end:  # a consumer at ~20 fps
            g = cap.newest(got[-1].seq if got else -1, timeout_s=1.0)
            assert g is not None and g.image.shape == (48, 64, 3)
            got.append(g)
            time.sleep(0.05)
        seqs = [g.seq for g in got]
        assert all(b > a for a, b in zip(seqs, seqs[1:]))
        with cap._cond:  # every frame was taken, dropped, or is the one waiting
            waiting = int(cap._slot is not None)
            assert cap.stats["frames"] == len(seqs) + cap.stats["dropped"] + waiting
        assert cap.stats["dropped"] > len(seqs)  # 100 fps into a 20 fps consumer
        assert max(b - a for a, b in zip(seqs, seqs[1:])) > 1  # gaps: the newest frame, not the next one
        phase["stall"] = True
        time.sleep(1.5)
        phase["stall"] = False
        time.sleep(0.5)
        phase["corrupt"] = True
        time.sleep(0.5)
        last = cap.newest(-1, timeout_s=1.0)
        assert last is not None and last.seq > seqs[-1]
        assert cap.stats["stalls"] == 1 and cap.stats["reconnects"] >= 1 and cap.stats["corrupt"] == 1
        assert cap.stats["longest_gap_s"] >= 1.0 and not cap.ended and cap.error is None
    finally:
        phase["stop"] = True
        cap.stop()


# ---------------------------------------------------------------------------------------------
# over real sockets: sim serve (subprocess) <-> the live tracker and the controller (this process)
# ---------------------------------------------------------------------------------------------
class SimServe:
    """`fishjax sim serve` in a subprocess: .url, .commands, .truth (per-frame jsonl), stop() -> summary."""

    def __init__(self, tmp: Path, *args):
        self.truth = tmp / "truth.jsonl"
        env = dict(os.environ, PYTHONPATH=os.pathsep.join([str(ROOT), os.environ.get("PYTHONPATH", "")]))
        cmd = [sys.executable, "-m", "fishjax.cli", "sim", "serve", "--port", "0", "--json", "--quiet"]
        self.proc = subprocess.Popen(
            [*cmd, "--truth", str(self.truth), *map(str, args)], stdout=subprocess.PIPE, text=True, env=env
        )
        self.lines: queue.Queue = queue.Queue()
        threading.Thread(target=lambda: [self.lines.put(x) for x in self.proc.stdout], daemon=True).start()
        self.url = self.commands = None

    def wait_ready(self, timeout_s: float = 120.0):
        if self.url is None:
            line = self.lines.get(timeout=timeout_s)  # 'serving http://..., commands udp://...'
            assert line.startswith("serving "), line
            self.url, self.commands = line.split()[1].rstrip(","), line.split()[3]
        return self

    def records(self, t0: float = 0.0, t1: float = float("inf")) -> list[dict]:
        rows = [json.loads(x) for x in self.truth.read_text().splitlines() if x.strip()]
        return [r for r in rows if t0 <= r["t"] <= t1]

    def wait_apart(self, gap_m: float = 0.1, hold_s: float = 0.4, timeout_s: float = 90.0):
        """Wait until every two robots' midlines (snout to tail, straight) have been more than gap_m apart
        for hold_s, so a tracker started now sees each robot on its own (the pool swims on between tests;
        robots touching as a track starts are found one by one, a frame or more later)."""
        s = np.linspace(0.0, 0.41, 9)  # m behind the snout
        t_end = time.time() + timeout_s
        while time.time() < t_end:
            rows = self.records(time.time() - hold_s)
            if len(rows) >= int(hold_s * 20):
                pose = np.array([r["pose"] for r in rows])  # (T, R, 3) snout x, y m, heading rad
                u = np.stack([np.cos(pose[..., 2]), np.sin(pose[..., 2])], -1)
                mid = pose[..., None, :2] - s[:, None] * u[..., None, :]  # (T, R, 9, 2)
                d = np.linalg.norm(mid[:, :, None, :, None] - mid[:, None, :, None], axis=-1).min((-2, -1))
                d[:, np.arange(d.shape[1]), np.arange(d.shape[1])] = np.inf
                if d.min() > gap_m + 0.1:  # + a robot's width
                    return self
            time.sleep(0.1)
        raise AssertionError(f"the pool's robots did not part by {gap_m} m in {timeout_s} s")

    def stop(self) -> dict:
        self.proc.send_signal(signal.SIGTERM)  # as Ctrl-C (sim serve turns it into one): the summary is printed
        self.proc.wait(timeout=30)
        out = []
        while not self.lines.empty():
            out.append(self.lines.get())
        return json.loads(out[-1])


@pytest.fixture(scope="module")
def pool(tmp_path_factory):
    """The stand-in pool, 3 robots, no noise (started first: it compiles while the tracker does)."""
    sim = SimServe(tmp_path_factory.mktemp("pool"), "--robots", 3, "--seed", 9, "--duration-s", 600)
    yield sim
    if sim.proc.poll() is None:
        sim.proc.kill()


@pytest.fixture(scope="module")
def tracker(pool):
    """The bundled tracker for exactly 3 robots, compiled once (each run restarts it afresh)."""
    from fishjax.runtime import enable_compilation_cache
    from fishjax.track.pipeline import build_tracker
    from fishjax.track.tracker import TrackerConfig

    enable_compilation_cache()
    tr = build_tracker(cfg=TrackerConfig(robots=3))
    tr.detector.compile()
    return tr


def _run(pool, tracker, **kw):
    from fishjax.realtime.control import run_formation

    t0 = time.time()
    summary = run_formation(pool.url, pool.commands, tracker=tracker, quiet=True, **kw)
    return t0, time.time(), summary


def test_formation_run_over_sockets(pool, tracker, tmp_path):
    """sim serve <-> formation run on localhost for a short schedule: the right robots are tied to the
    radio ids (identification), they approach the circle, a command arrives in every control period,
    and latency and drops are reported."""
    pool.wait_ready()
    out = tmp_path / "run.json"
    t0, t1, s = _run(pool, tracker, first_s=8.0, next_s=1.0, out=out)
    lv = s["live"]
    assert s["periods"] == s["schedule_periods"] == 250 and not s["interrupted"] and s["tracking_error"] is None
    assert s["commands_sent"] >= s["periods"] - s["missed_periods"]
    assert s["missed_periods"] <= 5
    assert 0 < lv["latency_ms_median"] < 500 and 0 < s["capture_to_command_ms_median"] < 500
    assert lv["frames_tracked"] > 100 and lv["dropped"] + lv["frames_tracked"] <= lv["frames_captured"] + 1
    assert sorted(s["id_map"].values()) == [0, 1, 2]

    rec = pool.records(t0, t1)
    ctrl = [r for r in rec if r["formation"] is not None]
    assert len(ctrl) > 200
    # a command every 40 ms period: as many as periods went by, none much later than the period's
    arrivals = np.concatenate([r["arrivals"] for r in ctrl[1:]])
    span_s = ctrl[-1]["t"] - ctrl[0]["t"]
    gaps_ms = 1e3 * np.diff(arrivals)
    assert abs(len(arrivals) - span_s / 0.04) < 0.05 * span_s / 0.04, (len(arrivals), span_s)
    assert np.median(gaps_ms) == pytest.approx(40, abs=8) and np.percentile(gaps_ms, 95) < 80, gaps_ms
    # the tracked pose of radio id r is robot r's (identification and calibration across processes)
    log = json.loads(out.read_text())["per_period"]
    ts = np.array([r["t"] for r in rec])
    err = []
    for p in log[-50:]:
        truth = np.array(rec[int(np.argmin(np.abs(ts - p["t"])))]["pose"])
        err.append(np.linalg.norm(np.array(p["obs_pose"])[:, :2] - truth[:, :2], axis=-1))
    assert np.median(err) < 0.05, np.median(err, 0)
    # the robots approach the circle (radius 0.6 m) during the equilateral phase
    eq = [r for r in ctrl if r["formation"] == "equilateral"]
    first = np.abs(np.array([r["radius_err_m"] for r in eq[:12]])).mean()
    last = np.abs(np.array([r["radius_err_m"] for r in eq[-25:]])).mean()
    worst_first = np.abs(np.array([r["radius_err_m"] for r in eq[:12]])).max()
    worst_last = np.abs(np.array([r["radius_err_m"] for r in eq[-25:]])).max()
    assert first > 0.1 and last < 0.4 * first and worst_last < 0.6 * worst_first, (first, last, worst_first, worst_last)


def test_formation_run_survives_receiver_gone_stall_and_corrupt_frames(pool, tracker, tmp_path):
    """Mid-run the pose receiver goes away, the stream stalls for 2 s and sends two corrupt frames: the
    loop goes on to the end of its schedule, commands keep coming every period (on held poses during the
    stall), and each event is counted in the summary.  The datagrams before that are as documented."""
    from fishjax.realtime.publish import UdpPublisher, UdpReceiver

    pool.wait_ready()
    rx = UdpReceiver()
    result = {}

    def run():
        result["t0"], result["t1"], result["s"] = _run(
            pool, tracker, first_s=5.0, next_s=0.5, identify_s=0.0, publish=[rx.url]
        )

    th = threading.Thread(target=run)
    th.start()
    msgs = []
    t_end = time.monotonic() + 120
    while len(msgs) < 20 and time.monotonic() < t_end and th.is_alive():
        m = rx.recv(0.5)
        if m is not None:
            msgs.append(m[0])
    rx.close()  # the receiver goes away
    time.sleep(0.5)
    inject = UdpPublisher([pool.commands])
    inject.send({"control": "stall", "seconds": 2.0})
    t_stall = time.time()
    time.sleep(2.8)
    inject.send({"control": "corrupt", "frames": 2})
    inject.close()
    th.join(timeout=120)
    assert not th.is_alive()
    s, lv = result["s"], result["s"]["live"]

    assert len(msgs) == 20
    m = msgs[-1]
    assert set(m) == {"t_capture", "frame", "latency_ms", "dropped", "robots"}
    assert len(m["robots"]) == 3 and m["latency_ms"] > 0 and m["dropped"] >= 0
    r = m["robots"][0]
    assert set(r) == {"id", "head", "body", "tail", "heading_rad", "score", "pool_m"}
    assert set(r["pool_m"]) == {"head", "body", "tail"} and 0 < r["pool_m"]["body"][0] < 3.0

    assert s["periods"] == s["schedule_periods"] and s["tracking_error"] is None and lv["capture_error"] is None
    assert lv["receiver_gone"] == 1 and lv["send_errors"] > 0
    assert lv["stalls"] == 1 and lv["reconnects"] >= 1 and lv["longest_gap_s"] >= 1.8
    assert lv["corrupt"] == 2
    assert s["held_periods"] >= 40  # the 2 s without frames
    rec = [r for r in pool.records(t_stall - 0.5, t_stall + 2.5) if r["formation"] is not None]
    arrivals = np.concatenate([r["arrivals"] for r in rec[1:]])
    assert len(rec) > 60 and abs(len(arrivals) - (rec[-1]["t"] - rec[0]["t"]) / 0.04) < 8  # on through the stall
    assert 1e3 * np.diff(arrivals).max() < 200
    assert sum(not r["sent"] for r in rec) >= 45  # the stall was in the stream


def test_live_command_and_generator(pool, tracker, tmp_path, monkeypatch, capsys):
    """`fishjax live URL --publish --record`: a datagram per tracked frame, the tracks, the summary and
    the recording written when it stops; `fishjax.live()` is the same loop as a generator."""
    import fishjax.track.pipeline
    from fishjax.cli import main
    from fishjax.realtime.publish import UdpReceiver

    pool.wait_ready().wait_apart()
    monkeypatch.setattr(fishjax.track.pipeline, "build_tracker", lambda *a, **k: tracker)  # compiled once
    rx = UdpReceiver()
    csv, rec = tmp_path / "live.csv", tmp_path / "rec"
    args = ["live", pool.url, "--robots", "3", "--calib", "default", "--publish", rx.url, "--out", csv]
    capsys.readouterr()
    assert main([*map(str, args), "--record", str(rec), "--max-frames", "12", "--json", "--quiet"]) == 0
    s = json.loads(capsys.readouterr().out)
    msgs = rx.drain()
    rx.close()
    assert s["frames_tracked"] == 12 and s["sent"] == 12 and s["calibration"] == "camera_model"
    assert [m["frame"] for m, _ in msgs] == sorted(m["frame"] for m, _ in msgs) and len(msgs) == 12
    assert all(len(m["robots"]) == 3 and "pool_m" in m["robots"][0] for m, _ in msgs)
    assert len(csv.read_text().splitlines()) == 1 + 3 * 12
    assert json.loads(csv.with_name("live.summary.json").read_text())["frames_tracked"] == 12
    assert len((rec / "poses.jsonl").read_text().splitlines()) == 12 and (rec / "frames.mp4").stat().st_size > 0

    pool.wait_apart()
    gen = fishjax.live(pool.url, tracker=tracker, calib="default")
    got = [next(gen) for _ in range(5)]
    gen.close()  # stops the capture
    assert [p.frame for p in got] == sorted({p.frame for p in got}) and all(len(p.robots) == 3 for p in got)
    assert all(0 < p.latency_ms < 1000 and 0 < p.robots[0]["pool_m"]["body"][1] < 2.0 for p in got)


def test_formation_run_command(pool, tracker, tmp_path, monkeypatch, capsys):
    """`fishjax formation run --source URL --commands udp://...`: parsed, run (the bundled policy), summary
    and log written.  (--safety works the same way; its first compile, ~25 s here, is left out.)"""
    import fishjax.track.pipeline
    from fishjax.cli import main

    pool.wait_ready()
    monkeypatch.setattr(fishjax.track.pipeline, "build_tracker", lambda *a, **k: tracker)
    out = tmp_path / "run.json"
    args = ["formation", "run", "--source", pool.url, "--commands", pool.commands, "--controller", "policy"]
    args += ["--first-s", "1", "--next-s", "0.2", "--identify-s", "0", "--out", out, "--json", "--quiet"]
    capsys.readouterr()
    assert main([str(a) for a in args]) == 0
    s = json.loads(capsys.readouterr().out)
    assert s["controller"] == "policy" and s["periods"] == s["schedule_periods"] == 35 and s["commands_sent"] >= 30
    assert len(json.loads(out.read_text())["per_period"]) >= 30


def test_sim_serve_summary(pool):
    """Last: the pool's own account of the runs above (commands, latency, faults injected)."""
    pool.wait_ready()
    s = pool.stop()
    assert s["commands"] > 400 and s["bad_commands"] == 0 and s["stalls_injected"] == 1
    assert s["corrupt_injected"] == 2 and s["command_interval_ms_median"] == pytest.approx(40, abs=8)
    assert 0 < s["frame_to_command_ms_median"] < 500
    assert s["http_connections"] >= 3  # a connection per run, and one reopened after the stall
