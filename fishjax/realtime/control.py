"""`fishjax formation run`: the closed loop across process boundaries.

    camera stream --(LiveTracker)--> poses --(ids -> radio ids)--> controller --> one UDP command per period

1. Identification.  Tracker identities are arbitrary; the radio ids are what the robots answer to.  For
   `identify_s` every robot r swims at one tail-beat and turns by its own offset (evenly spaced from
   right to left); each track's turn rate (a line fitted to its unwrapped heading over the second half,
   after the yaw lag) is matched to the offsets' (Hungarian), which ties track ids to radio ids.  With
   identify_s 0 the tracker's ids are taken as the radio ids.
2. Control.  Every tracked frame is one control period of the formation task's controller (the baseline
   or the PPO policy, optionally through the safety layer) on a `FormationState` fed with the tracked
   poses, as the in-process vision loop (`formation.vision`) does: body point -> position, body->head ->
   heading (held when the head is not seen), a robot not seen is held.  Frames skipped (dropped, a stall)
   are periods too: the controller steps through them on held poses (by the frames' indices: the stream's
   X-Frame stamps when it has them), and when no frame comes for two periods it steps on held poses at the
   period's pace, so the schedule keeps to the wall clock and a command goes out every period.
3. Commands: {"t": unix s, "period": k, "frame": stream frame, "formation": name,
   "robots": [{"id", "freq_hz", "offset_rad"}]} (the controller's action scaled as the task scales it:
   `formation.actions`), to --commands.  At the end every robot is told to rest (freq_hz 0).

The schedule is the formation evaluation's (equilateral -> isosceles right -> 30-60-90), its lengths
`first_s`, `next_s`; the run ends with it (or Ctrl-C, or the stream's end).
"""

from __future__ import annotations

import sys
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


def _state0(params, pose):
    """A FormationState at t 0 with every observation at the poses (R, 3) measured; its world is a
    placeholder (the controller reads only what it observes)."""
    import jax
    import jax.numpy as jnp

    from fishjax.formation import env as E
    from fishjax.formation.actions import AMP_RAD
    from fishjax.formation.geometry import best_assignment, circle_geometry
    from fishjax.formation.types import HIST, VHIST

    _, st = E.reset(jax.random.key(0), params)
    pose = jnp.asarray(pose, jnp.float32)
    w = params.world
    speed = min(w.k_speed * IDENTIFY_FREQ_HZ * AMP_RAD, w.max_speed_mps)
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


def make_tick(act, ctrl, params):
    """jitted tick(state, a_prev (R, 2), seen_pose (R, 3), seen (R,), key) -> (state, obs, a (R, 2)):
    one control period: the last command recorded, the period's measurement (held where not seen, the
    heading held where NaN), the controller's next command."""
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
        return new, obs, jnp.clip(act(key, obs, new, params, ctrl), -1.0, 1.0)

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
    st_dummy = _state0(params, np.zeros((robots, 3)))
    a0 = first(st_dummy, jax.random.key(0))
    jax.block_until_ready(tick(st_dummy, a0, jnp.zeros((robots, 3)), jnp.ones(robots, bool), jax.random.key(1)))
    control_compile_s = time.perf_counter() - t_c0

    lt = LiveTracker(source, robots=robots, calib=calib, tracker=tracker, checkpoint=checkpoint, publish=publish)
    log = (lambda s: None) if quiet else (lambda s: print(s, file=sys.stderr, flush=True))
    log(
        f"formation run: tracker compiled in {lt.compile_s.get('total_s', 0):.1f} s, controller in "
        f"{control_compile_s:.1f} s; {name}{' + safety' if safety else ''}; commands -> {commands}"
    )
    offsets = identify_offsets(robots)
    series: dict = {}
    id_map: dict = {} if identify_s > 0 else {i: i for i in range(robots)}
    identified = identify_s <= 0
    rates: dict = {}
    state = a = None
    k = 0  # control periods run
    ctrl_frame = None  # the stream frame the controller state stands at
    last_tick = None
    per_period = []
    held_ticks = watchdog_ticks = 0
    tick_ms = []
    t_ident = None
    key = jax.random.key(0)
    interrupted = False
    status_t = 0.0

    def send(a_cmd, frame):
        f, o = to_command(a_cmd)
        formation = E.FORMATIONS[int(phase_index(state))] if state is not None else None
        sender.send(command_message(f, o, k, frame, formation))

    try:
        for poses in lt.run(idle_s=dt):
            now = time.time()
            if stop is not None and stop.is_set():
                break
            if state is None:  # identification, then the first control state
                if poses is None:
                    continue
                if t_ident is None:
                    t_ident = now
                if not identified and now - t_ident < identify_s:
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
                pose, seen = _measure(poses, id_map, robots)
                if not seen.all():
                    continue  # wait until every robot is seen once
                pose[:, 2] = np.where(np.isnan(pose[:, 2]), 0.0, pose[:, 2])
                state = _state0(params, pose)
                key, k_act = jax.random.split(key)
                a = first(state, k_act)
                ctrl_frame = _frame_of(poses)
                send(a, ctrl_frame)
                last_tick = time.monotonic()
                continue
            if poses is None:  # no frame for a period: step on held poses at the period's pace
                if time.monotonic() - last_tick < 2 * dt:
                    continue
                steps, frame, pose, seen = 1, None, np.zeros((robots, 3), np.float32), np.zeros(robots, bool)
                watchdog_ticks += 1
            else:
                frame = _frame_of(poses)
                steps = max(1, min(frame - ctrl_frame, 50))
                pose, seen = _measure(poses, id_map, robots)
            t0 = time.perf_counter()
            for s in range(steps):
                meas = s == steps - 1
                key, k_act = jax.random.split(key)
                state, _, a_new = tick(
                    state, a, jnp.asarray(pose if meas else np.zeros_like(pose)), jnp.asarray(seen & meas), k_act
                )
                a = a_new
                k += 1
            held_ticks += steps - 1
            ctrl_frame = frame if frame is not None else ctrl_frame + 1
            send(a, frame)
            a_np = np.asarray(a)
            tick_ms.append(1e3 * (time.perf_counter() - t0))
            last_tick = time.monotonic()
            per_period.append(
                dict(
                    period=k,
                    frame=frame,
                    t=round(now, 4),
                    seen=int(seen.sum()),
                    latency_ms=None if poses is None else round(poses.latency_ms, 2),
                    phase=int(phase_index(state)),
                    action=np.round(a_np, 4).tolist(),
                    obs_pose=np.round(np.asarray(state.obs_pose), 4).tolist(),
                )
            )
            if not quiet and time.monotonic() - status_t > 5.0:
                status_t = time.monotonic()
                log(f"period {k}/{n_periods}: {E.FORMATIONS[int(phase_index(state))]}; " + lt.status())
            if k >= n_periods:
                break
    except KeyboardInterrupt:
        interrupted = True
    finally:
        # every robot rests: a loop that stops must not leave them swimming on its last command
        sender.send(command_message(np.zeros(robots), np.zeros(robots), k, None, None))
        live_summary = lt.close()
    summary = dict(
        controller=name,
        safety=safety,
        periods=k,
        schedule_periods=n_periods,
        commands_sent=sender.stats["sent"],
        command_send_errors=sender.stats["send_errors"],
        held_periods=held_ticks,
        watchdog_periods=watchdog_ticks,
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


def _frame_of(poses) -> int:
    """The stream's frame index (X-Frame stamp), else the capture count."""
    if poses.stamp and "frame" in poses.stamp:
        return int(poses.stamp["frame"])
    return int(poses.frame)


def format_summary(s: dict) -> str:
    lv = s["live"]
    return (
        f"{s['periods']} of {s['schedule_periods']} control periods ({s['held_periods']} on held poses after skipped "
        f"frames, {s['watchdog_periods']} with no frame); {s['commands_sent']} commands sent "
        f"({s['command_send_errors']} send errors); ids {s['id_map']}; tick {s['tick_ms_median']} ms median\n"
        f"live: {lv['frames_tracked']} of {lv['frames_captured']} frames tracked, {lv['dropped']} dropped, "
        f"{lv['corrupt']} corrupt, {lv['stalls']} stalls; latency median {lv['latency_ms_median']} ms, "
        f"p90 {lv['latency_ms_p90']} ms"
    )
