"""`fishjax formation run`: the closed loop across process boundaries.

    camera stream --(LiveTracker)--> poses --(ids -> radio ids)--> controller --> one UDP command per period

1. Identification.  Tracker identities are arbitrary; the radio ids are what the robots answer to.  For
   `identify_s` every robot r swims at one tail-beat and turns by its own offset (evenly spaced from
   right to left); each track's turn rate (a line fitted to its unwrapped heading over the second half,
   after the yaw lag) is matched to the offsets' (Hungarian), which ties track ids to radio ids.  With
   identify_s 0 the tracker's ids are taken as the radio ids.
2. Control.  A clock of its own (the tracker runs on another thread) cuts the wall clock into control
   periods from the first tracked frame on.  In each period one command goes out: at the period's first
   new tracked frame, else at the period's end on held poses (the tracker behind, a stall).  Periods the
   loop itself was too late for (a starved CPU) are stepped on held poses before the next, without a
   command, so the schedule keeps to the wall clock.  Each period is one step of the formation task's
   controller (the baseline or the PPO policy, optionally through the safety layer) on a
   `FormationState` fed with the tracked poses, as the in-process vision loop (`formation.vision`) does:
   body point -> position, body->head -> heading (held when the head is not seen); a robot not seen
   is held.
3. Commands: {"t": unix s, "period": k, "frame": stream frame, "formation": name,
   "robots": [{"id", "freq_hz", "offset_rad"}]} (the controller's action scaled as the task scales it:
   `formation.actions`), to --commands.  At the end every robot is told to rest (freq_hz 0).

The schedule is the formation evaluation's (equilateral -> isosceles right -> 30-60-90), its lengths
`first_s`, `next_s`; the run ends with it (or Ctrl-C, or the stream's end).
"""

from __future__ import annotations

import sys
import threading
import time
from pathlib import Path

import numpy as np

BUNDLED_POLICY = Path(__file__).resolve().parent.parent / "weights" / "formation_policy.msgpack"
IDENTIFY_FREQ_HZ = 1.4
IDENTIFY_OFFSET_RAD = 0.45


def make_controller(name: str, weights=None, safety: bool = False):
    """(act, ctrl) of `formation.evaluate.controller_fn` for "baseline" or "policy" (weights: file or
    workdir, None: bundled), wrapped in the safety layer if asked."""
    from fishjax.formation import evaluate as V
    from fishjax.formation.safety import SafetyParams

    sp = SafetyParams() if safety else None
    if name == "policy":
        from fishjax.formation.ppo import load_weights

        net, params = load_weights(weights or BUNDLED_POLICY)
        return V.controller_fn("policy", params, net, safety=sp)
    return V.controller_fn(name, safety=sp)


def identify_offsets(n: int) -> np.ndarray:
    """(n,) turning offsets of the identification manoeuvre, rad, evenly spaced."""
    return np.linspace(-IDENTIFY_OFFSET_RAD, IDENTIFY_OFFSET_RAD, n) if n > 1 else np.zeros(1)


def match_turn_rates(series: dict, offsets: np.ndarray, params_world) -> tuple[dict, dict]:
    """Tie track ids to radio ids: series {track id: [(t s, heading rad)]}, offsets (R,) commanded.

    Returns ({track id: radio id}, {track id: fitted turn rate rad/s})."""
    from scipy.optimize import linear_sum_assignment

    w = params_world
    expected = w.k_turn * offsets * (IDENTIFY_FREQ_HZ + w.turn_f0_hz)  # steady-state turn rates, rad/s
    rates = {}
    for tid, pts in series.items():
        pts = np.asarray(pts, np.float64)
        if len(pts) < 4:
            continue
        t, h = pts[:, 0], np.unwrap(pts[:, 1])
        half = t >= t[0] + 0.5 * (t[-1] - t[0])
        if half.sum() < 3:
            continue
        rates[tid] = float(np.polyfit(t[half], h[half], 1)[0])
    tids = sorted(rates)
    if not tids:
        return {}, {}
    cost = np.abs(np.array([rates[t] for t in tids])[:, None] - expected[None])
    rows, cols = linear_sum_assignment(cost)
    return {int(tids[r]): int(c) for r, c in zip(rows, cols)}, rates


def make_start(params):
    """jitted start(pose (R, 3)) -> a FormationState at t 0 with every observation at the poses measured
    (pool metres, rad); its world is a placeholder (the controller reads only what it observes).  Jitted
    so the first control period, in the loop, does not wait for eager array code."""
    import jax
    import jax.numpy as jnp

    from fishjax.formation import env as E
    from fishjax.formation.actions import AMP_RAD
    from fishjax.formation.geometry import best_assignment, circle_geometry
    from fishjax.formation.types import HIST, VHIST

    w = params.world
    speed = min(w.k_speed * IDENTIFY_FREQ_HZ * AMP_RAD, w.max_speed_mps)

    @jax.jit
    def start(pose):
        _, st = E.reset(jax.random.key(0), params)
        pose = jnp.asarray(pose, jnp.float32)
        st = st.replace(
            obs_pose=pose,
            obs_hist=jnp.tile(pose[None], (VHIST, 1, 1)),
            pose_hist=jnp.tile(pose[None], (HIST, 1, 1)),
            vel_est=jnp.zeros_like(st.vel_est),
            model_speed=jnp.full_like(st.model_speed, speed),
            drift_est=jnp.zeros_like(st.drift_est),
        )
        geo = circle_geometry(pose, params)
        return st.replace(assign=best_assignment(geo, st.formation[0], st.assign, params.replace(assign_margin=0.0)))

    return start


def make_tick(act, ctrl, params):
    """jitted tick(state, a_prev (R, 2), seen_pose (R, 3), seen (R,), key) -> (state, a (R, 2)): one
    control period: the last command recorded, the period's measurement (held where not seen, the
    heading held where NaN) and the controller's next command.  And first(state, key) -> a (R, 2)."""
    import jax
    import jax.numpy as jnp

    from fishjax.formation import env as E

    @jax.jit
    def tick(state, a_prev, seen_pose, seen, key):
        new = state.replace(t=state.t + 1, act_hist=jnp.concatenate([a_prev[None], state.act_hist[:-1]], 0))
        h = jnp.where(jnp.isnan(seen_pose[:, 2]), state.obs_pose[:, 2], seen_pose[:, 2])
        seen_pose = jnp.where(seen[:, None], seen_pose.at[:, 2].set(h), state.obs_pose)
        new = E.apply_measurement(state, new, seen_pose, ~seen, a_prev, params)
        obs = E.observe(new, params)
        return new, jnp.clip(act(key, obs, new, params, ctrl), -1.0, 1.0)

    @jax.jit
    def first(state, key):
        obs = E.observe(state, params)
        return jnp.clip(act(key, obs, state, params, ctrl), -1.0, 1.0)

    return tick, first


def to_command(a) -> tuple[np.ndarray, np.ndarray]:
    """Policy actions (R, 2) in [-1, 1] -> (tail-beat Hz (R,), turning offset rad (R,))."""
    from fishjax.formation.actions import FREQ_HALF_HZ, FREQ_MID_HZ, OFFSET_MAX_RAD

    a = np.clip(np.asarray(a, np.float64), -1.0, 1.0)
    return FREQ_MID_HZ + FREQ_HALF_HZ * a[:, 0], OFFSET_MAX_RAD * a[:, 1]


def command_message(freq, offset, period: int, frame, formation) -> dict:
    return dict(
        t=round(time.time(), 6),
        period=int(period),
        frame=None if frame is None else int(frame),
        formation=formation,
        robots=[
            dict(id=i, freq_hz=round(float(f), 4), offset_rad=round(float(o), 4))
            for i, (f, o) in enumerate(zip(freq, offset))
        ],
    )


def _measure(poses, id_map: dict, n: int):
    """Poses -> seen poses (n, 3) (pool metres, rad; heading NaN when not known) and seen (n,) by radio id."""
    pose = np.zeros((n, 3), np.float32)
    seen = np.zeros(n, bool)
    for r in poses.robots:
        rid = id_map.get(r["id"])
        if rid is None or r["score"] <= 0 or "pool_m" not in r:
            continue  # an unmapped identity, a coasting prediction (score 0), no calibration
        b = r["pool_m"]["body"]
        pose[rid] = [b[0], b[1], np.nan if r["heading_rad"] is None else r["heading_rad"]]
        seen[rid] = True
    return pose, seen


def run_formation(
    source,
    commands,
    controller: str = "baseline",
    weights=None,
    safety: bool = False,
    robots: int = 3,
    calib="default",
    first_s: float = 40.0,
    next_s: float = 25.0,
    identify_s: float = 1.6,
    out=None,
    publish=(),
    checkpoint=None,
    quiet: bool = False,
    tracker=None,
    stop=None,
) -> dict:
    """The closed loop (module docstring) until the schedule ends, Ctrl-C, the stream's end or `stop`
    (a threading.Event); returns the summary (also written to `out` with the per-period log)."""
    import json

    import jax
    import jax.numpy as jnp

    from fishjax.formation import env as E
    from fishjax.formation.geometry import phase_index
    from fishjax.realtime.loop import LiveTracker
    from fishjax.realtime.publish import UdpPublisher
    from fishjax.runtime import stop_requested

    name = controller
    if robots != 3:
        raise ValueError("the formation task is for 3 robots (its gap sequences are triangles)")
    act, ctrl = make_controller(name, weights, safety)
    params = E.make_params(
        "none", eval_schedule=True, first_phase_s=(first_s, first_s), next_phase_s=(next_s, next_s), n_robots=robots
    )
    dt = params.world.dt_s
    n_periods = int(round(first_s / dt)) + (E.N_PHASES - 1) * int(round(next_s / dt))
    tick, first = make_tick(act, ctrl, params)
    sender = UdpPublisher([commands])
    t_c0 = time.perf_counter()
    start = make_start(params)
    phase_of = jax.jit(phase_index)  # eager, its first call in the loop would compile op by op
    # warm up on arguments made as the loop makes them (a split key, arrays from numpy): any other
    # kind of argument has the first period in the loop compile again (~40 ms each here)
    k_warm = jax.random.split(jax.random.key(0))[1]
    st_dummy = start(np.zeros((robots, 3), np.float32))
    a0 = first(st_dummy, k_warm)
    int(phase_of(st_dummy))
    for _ in range(2):
        st_dummy, a0 = tick(
            st_dummy, a0, jnp.asarray(np.zeros((robots, 3), np.float32)), jnp.asarray(np.ones(robots, bool)), k_warm
        )
    jax.block_until_ready(a0)
    control_compile_s = time.perf_counter() - t_c0

    lt = LiveTracker(source, robots=robots, calib=calib, tracker=tracker, checkpoint=checkpoint, publish=publish)
    log = (lambda s: None) if quiet else (lambda s: print(s, file=sys.stderr, flush=True))
    log(
        f"formation run: tracker compiled in {lt.compile_s.get('total_s', 0):.1f} s, controller in "
        f"{control_compile_s:.1f} s; {name}{' + safety' if safety else ''}; commands -> {commands}"
    )
    newest = _Newest()
    tracking = threading.Thread(target=newest.feed, args=(lt,), name="fishjax-track", daemon=True)
    tracking.start()
    offsets = identify_offsets(robots)
    series: dict = {}
    id_map: dict = {} if identify_s > 0 else {i: i for i in range(robots)}
    identified = identify_s <= 0
    rates: dict = {}
    state = a = None
    k = 0  # control periods run
    per_period = []
    held = missed = 0
    tick_ms, cmd_latency_ms = [], []
    t_ident = None
    key = jax.random.key(0)
    interrupted = False
    status_t = 0.0
    origin = None  # monotonic s where period window 0 starts
    w_last = -1  # the last window a command went out in
    seen_seq = -1  # the newest tracked frame used

    def send(a_cmd, frame, poses):
        f, o = to_command(a_cmd)
        formation = E.FORMATIONS[int(phase_of(state))] if state is not None else None
        sender.send(command_message(f, o, k, frame, formation))
        if poses is not None:
            cmd_latency_ms.append(1e3 * (time.time() - poses.t_capture))

    try:
        while k < n_periods:
            if stop is not None and stop.is_set():
                break
            if stop_requested():  # a Ctrl-C Python dropped (it landed in a gc callback)
                interrupted = True
                break
            if origin is None:  # the clock starts at the first tracked frame
                poses = newest.wait(seen_seq, 0.5)
                if poses is None:
                    if newest.ended:
                        break
                    continue
                origin = time.monotonic() - 0.5 * dt  # frames arrive mid-window
                w = 0
            else:
                w = max(w_last + 1, int((time.monotonic() - origin) // dt))
                end = origin + (w + 1) * dt
                # the window's command goes out on its first new frame, else at its end on held poses
                poses = newest.wait(seen_seq, max(end - time.monotonic(), 0.0))
                if poses is None and newest.ended:
                    break
                if poses is None and time.monotonic() < end:
                    continue
            skipped, w_last = w - w_last - 1, w  # windows the loop itself was too late for
            if poses is not None:
                seen_seq = poses.frame
            if state is None:  # identification, then the first control state
                if poses is not None and t_ident is None:
                    t_ident = poses.t_capture
                if not identified and (poses is None or poses.t_capture - t_ident < identify_s):
                    if poses is not None:
                        for r in poses.robots:
                            if r["heading_rad"] is not None and r["score"] > 0:
                                series.setdefault(r["id"], []).append((poses.t_capture, r["heading_rad"]))
                    sender.send(command_message(np.full(robots, IDENTIFY_FREQ_HZ), offsets, -1, None, None))
                    continue
                if not identified:
                    id_map, rates = match_turn_rates(series, offsets, params.world)
                    left = [r for r in range(robots) if r not in id_map.values()]
                    for tid in sorted({r["id"] for r in poses.robots} - set(id_map)):
                        if left:
                            id_map[tid] = left.pop(0)
                    identified = True
                    rounded = {t: round(v, 2) for t, v in rates.items()}
                    log(f"identified: track id -> robot id {id_map}; turn rates {rounded} rad/s")
                pose, seen = (None, None) if poses is None else _measure(poses, id_map, robots)
                if seen is None or not seen.all():  # every robot must be seen once; they swim on meanwhile
                    sender.send(command_message(np.full(robots, IDENTIFY_FREQ_HZ), offsets, -1, None, None))
                    continue
                pose[:, 2] = np.where(np.isnan(pose[:, 2]), 0.0, pose[:, 2])
                state = start(pose.astype(np.float32))
                key, k_act = jax.random.split(key)
                a = first(state, k_act)
                send(a, _frame_of(poses), poses)
                continue
            t0 = time.perf_counter()
            no_pose, not_seen = np.zeros((robots, 3), np.float32), np.zeros(robots, bool)
            for _ in range(min(skipped, n_periods - k - 1)):  # the schedule keeps to the wall clock
                key, k_act = jax.random.split(key)
                state, a = tick(state, a, jnp.asarray(no_pose), jnp.asarray(not_seen), k_act)
                k += 1
                missed += 1
            if poses is None:  # no new frame in this window (the tracker behind, a stall): held poses
                frame, pose, seen = None, no_pose, not_seen
                held += 1
            else:
                frame = _frame_of(poses)
                pose, seen = _measure(poses, id_map, robots)
            key, k_act = jax.random.split(key)
            state, a = tick(state, a, jnp.asarray(pose), jnp.asarray(seen), k_act)
            k += 1
            send(a, frame, poses)
            a_np = np.asarray(a)
            tick_ms.append(1e3 * (time.perf_counter() - t0))
            per_period.append(
                dict(
                    period=k,
                    frame=frame,
                    t=round(time.time(), 4),
                    seen=int(seen.sum()),
                    latency_ms=None if poses is None else round(poses.latency_ms, 2),
                    phase=int(phase_of(state)),
                    action=np.round(a_np, 4).tolist(),
                    obs_pose=np.round(np.asarray(state.obs_pose), 4).tolist(),
                )
            )
            if not quiet and time.monotonic() - status_t > 5.0:
                status_t = time.monotonic()
                log(f"period {k}/{n_periods}: {E.FORMATIONS[int(phase_of(state))]}; " + lt.status())
    except KeyboardInterrupt:
        interrupted = True
    finally:
        # every robot rests: a loop that stops must not leave them swimming on its last command
        sender.send(command_message(np.zeros(robots), np.zeros(robots), k, None, None))
        lt.stop()
        tracking.join(timeout=10.0)
        live_summary = lt.close()
    summary = dict(
        controller=name,
        safety=safety,
        periods=k,
        schedule_periods=n_periods,
        commands_sent=sender.stats["sent"],
        command_send_errors=sender.stats["send_errors"],
        command_receiver_gone=sender.stats["receiver_gone"],
        held_periods=held,
        missed_periods=missed,
        measured_periods=k - held - missed,
        capture_to_command_ms_median=round(float(np.median(cmd_latency_ms)), 2) if cmd_latency_ms else None,
        capture_to_command_ms_p90=round(float(np.percentile(cmd_latency_ms, 90)), 2) if cmd_latency_ms else None,
        tracking_error=newest.error,
        tick_ms_median=round(float(np.median(tick_ms)), 3) if tick_ms else None,
        id_map={str(t): r for t, r in id_map.items()},
        turn_rates={str(t): round(v, 3) for t, v in rates.items()},
        control_compile_s=round(control_compile_s, 2),
        interrupted=interrupted,
        live=live_summary,
    )
    sender.close()
    if out:
        Path(out).parent.mkdir(parents=True, exist_ok=True)
        Path(out).write_text(json.dumps(dict(summary, per_period=per_period)))
    return summary


class _Newest:
    """The newest Poses of a LiveTracker run on another thread (the control clock must not wait for
    the tracker)."""

    def __init__(self):
        self.cond = threading.Condition()
        self.poses = None
        self.ended = False
        self.error = None

    def feed(self, lt):
        try:
            for p in lt.run():
                with self.cond:
                    self.poses = p
                    self.cond.notify_all()
        except Exception as e:  # noqa: BLE001  (reported in the summary, the loop ends)
            self.error = f"{type(e).__name__}: {e}"
        finally:
            with self.cond:
                self.ended = True
                self.cond.notify_all()

    def wait(self, after: int, timeout_s: float):
        """The newest poses with frame > after, waiting up to timeout_s; None if none came."""
        with self.cond:
            self.cond.wait_for(lambda: (self.poses is not None and self.poses.frame > after) or self.ended, timeout_s)
            p = self.poses
            return p if p is not None and p.frame > after else None


def _frame_of(poses) -> int:
    """The stream's frame index (X-Frame stamp), else the capture count."""
    if poses.stamp and "frame" in poses.stamp:
        return int(poses.stamp["frame"])
    return int(poses.frame)


def format_summary(s: dict) -> str:
    lv = s["live"]
    return (
        f"{s['periods']} of {s['schedule_periods']} control periods ({s['held_periods']} without a new frame, on "
        f"held poses; {s['missed_periods']} the loop was too late for); {s['commands_sent']} commands sent "
        f"({s['command_send_errors']} send errors); capture -> command median {s['capture_to_command_ms_median']} ms; "
        f"ids {s['id_map']}; tick {s['tick_ms_median']} ms median\n"
        f"live: {lv['frames_tracked']} of {lv['frames_captured']} frames tracked, {lv['dropped']} dropped, "
        f"{lv['corrupt']} corrupt, {lv['stalls']} stalls; latency median {lv['latency_ms_median']} ms, "
        f"p90 {lv['latency_ms_p90']} ms"
    )
