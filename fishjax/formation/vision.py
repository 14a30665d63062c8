"""Vision in the loop (issue 5, part 5): the controller acts on what the tracker sees in rendered frames.

Every control step (40 ms of simulated time): the simulator's frame is rendered with `fishjax.render.scene`
(the demo's camera and water), `fishjax.track` (bundled TAB + IOL weights, exactly-3-robots mode) finds
the robots in it, and the observed poses the controller reads are the tracked ones only: body keypoint
-> position, head - body direction -> heading (it includes the head's yaw recoil), held when a robot is
not found.  Tracker identities are tied to robots once, on the first frame, by nearest true position (the
operator knows which radio drives which robot); a new identity later takes the robot nearest to it among
those no seen track holds.  The physics noise is the chosen noise's; the observation noise, latency and
dropped frames of the state-feedback environment are off (the tracker is the observation).  The loop
is synchronous (the simulation waits for the tracker), so its rate says whether it would keep up with the
25 Hz camera.

`run(act, ctrl, seeds, ...)` -> (rows as `evaluate.phase_metrics` plus loop-rate fields, the same rows of
the state-feedback controller on the same starts and schedule).
"""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np


def vision_params(noise: str, first_s: float, next_s: float):
    from fishjax.formation import env as E

    p = E.make_params(noise, eval_schedule=True, first_phase_s=(first_s, first_s), next_phase_s=(next_s, next_s))
    return p.replace(pos_noise_m=0.0, heading_noise_rad=0.0, latency_min=0, latency_max=0, drop_prob=0.0)


def _tracked_to_robots(res, cam, id_map, last_xy, true_xy, n):
    """FrameResult -> seen poses (n, 3) pool metres + rad, seen (n,) bool; updates id_map {track id: robot}."""
    from scipy.optimize import linear_sum_assignment

    pose = np.zeros((n, 3), np.float32)
    seen = np.zeros(n, bool)
    kps = np.asarray(res.kps)
    if len(res.track_ids) == 0:
        return pose, seen
    body = cam.to_m(kps[:, 1, :2])
    head = cam.to_m(kps[:, 0, :2])
    ok = kps[:, 1, 2] > 0
    if not id_map:  # first sight: tie identities to robots by nearest true position
        idx = np.nonzero(ok)[0]
        d = np.linalg.norm(body[idx, None] - true_xy[None], axis=-1)
        for a, b in zip(*linear_sum_assignment(d)):
            id_map[int(res.track_ids[idx[a]])] = int(b)
    claimed = {id_map[int(t)] for t, o in zip(res.track_ids, ok) if o and int(t) in id_map}
    for m, (tid, o) in enumerate(zip(res.track_ids, ok)):
        tid = int(tid)
        if not o:
            continue
        if tid not in id_map:
            free = [r for r in range(n) if r not in claimed]
            if not free:
                continue
            r = min(free, key=lambda r: np.linalg.norm(last_xy[r] - body[m]))
            id_map[tid] = r
            claimed.add(r)
        r = id_map[tid]
        d = head[m] - body[m]
        h_ok = kps[m, 0, 2] > 0 and np.hypot(*d) > 0.02
        pose[r] = [body[m, 0], body[m, 1], np.arctan2(d[1], d[0]) if h_ok else np.nan]
        seen[r] = True
    return pose, seen


def run_start(act, ctrl, seed: int, params, tracker, video=None, title: str = "") -> dict:
    """One start under vision: per-step errors (1, T, R), contacts, phase, and seconds per stage (T,)."""
    import cv2
    import jax
    import jax.numpy as jnp

    from fishjax.formation import env as E
    from fishjax.formation import evaluate as V
    from fishjax.formation.types import GAPS_DEG
    from fishjax.render import scene as sc
    from fishjax.render.camera import Camera
    from fishjax.render.geometry import geometry_m
    from fishjax.sim import world

    n = params.n_robots
    n_steps = V.episode_steps(params)

    @jax.jit
    def control_step(key, obs, state):
        key_act, key_env = jax.random.split(key)
        a = jnp.clip(act(key_act, obs, state, params, ctrl), -1.0, 1.0)
        _, new, _, _, _, info = E.step(key_env, state, a, params)
        p, h, q = world.pose(new.world, params.world)
        return new, a, info, geometry_m(p, h, q)

    @jax.jit
    def apply_measurement(prev, new, seen_pose, seen, a):
        # A robot not found, or found without its head, keeps its last heading (and, unseen, its pose).
        seen_pose = seen_pose.at[:, 2].set(jnp.where(jnp.isnan(seen_pose[:, 2]), prev.obs_pose[:, 2], seen_pose[:, 2]))
        new = E.apply_measurement(prev, new, seen_pose, ~seen, a, params)
        return E.observe(new, params), new

    key_reset, key_run = jax.random.split(jax.random.key(seed))
    obs, state = jax.jit(E.reset)(key_reset, params)
    keys = jax.random.split(key_run, n_steps)
    scene = sc.make_scene(np.random.default_rng(seed), n, camera=Camera())
    cam = scene.camera
    alive = np.ones(n, bool)
    id_map, rec = {}, {k: [] for k in ("radius_err_m", "gap_err_rad", "contact", "phase")}
    times = {k: [] for k in ("control", "render", "track", "total")}
    seen_frac = []
    writer = None
    if video:
        Path(video).parent.mkdir(parents=True, exist_ok=True)
        writer = cv2.VideoWriter(str(video), cv2.VideoWriter_fourcc(*"mp4v"), 25.0, (sc.IMAGE_W, sc.IMAGE_H))
    centre_px = cam.to_px(np.asarray(params.centre_m))
    r_px = params.radius_m * cam.px_per_m
    for t in range(n_steps):
        t0 = time.perf_counter()
        new, a, info, geom = control_step(keys[t], obs, state)
        geom = {k: np.asarray(v) for k, v in geom.items()}
        t1 = time.perf_counter()
        img = sc.water(scene, t)
        sc.draw_robots(img, scene, sc.to_pixels(geom, cam, alive))
        img = sc.finish(img, scene, t)
        t2 = time.perf_counter()
        res = tracker.step(img, t, f"{seed}_{t}")
        true_xy = np.asarray(new.world.pos)
        seen_pose, seen = _tracked_to_robots(res, cam, id_map, np.asarray(state.obs_pose[:, :2]), true_xy, n)
        obs, state = apply_measurement(state, new, jnp.asarray(seen_pose), jnp.asarray(seen), a)
        jax.block_until_ready(obs)
        t3 = time.perf_counter()
        times["control"].append(t1 - t0)
        times["render"].append(t2 - t1)
        times["track"].append(t3 - t2)
        times["total"].append(t3 - t0)
        seen_frac.append(seen.mean())
        for k in rec:
            rec[k].append(np.asarray(info[k]))
        if writer is not None:
            sh = 4
            c = tuple(int(round(v * (1 << sh))) for v in centre_px)
            cv2.circle(img, c, int(round(r_px * (1 << sh))), (235, 235, 235), 1, cv2.LINE_AA, sh)
            for r in range(n):  # what the controller saw: tracked body point and heading
                if seen[r]:
                    b = cam.to_px(seen_pose[r, :2])
                    hd = seen_pose[r, 2] if np.isfinite(seen_pose[r, 2]) else 0.0
                    e = cam.to_px(seen_pose[r, :2] + 0.12 * np.array([np.cos(hd), np.sin(hd)]))
                    cv2.arrowedLine(img, tuple(int(v) for v in b), tuple(int(v) for v in e), (0, 255, 255), 2)
                    cv2.putText(
                        img, str(r), tuple(int(v) + 6 for v in b), cv2.FONT_HERSHEY_SIMPLEX, 0.45, (0, 255, 255), 1
                    )
            p = int(info["phase"])
            lines = [
                f"vision in the loop: {title}  t={(t + 1) * params.world.dt_s:5.1f} s  loop {1.0 / max(t3 - t0, 1e-6):4.1f} Hz",
                f"{E.FORMATIONS[p]} gaps {'/'.join(str(int(x)) for x in GAPS_DEG[p])} deg",
                f"worst |radius err| {100 * np.abs(info['radius_err_m']).max():4.1f} cm  "
                f"worst |gap err| {np.rad2deg(np.abs(info['gap_err_rad'])).max():5.1f} deg",
            ]
            for i, line in enumerate(lines):
                cv2.putText(
                    img, line, (70, 16 + 15 * i), cv2.FONT_HERSHEY_SIMPLEX, 0.42, (255, 255, 255), 1, cv2.LINE_AA
                )
            writer.write(img)
    if writer is not None:
        writer.release()
    out = {k: np.stack(v)[None] for k, v in rec.items()}
    out["phase"] = out["phase"].reshape(1, -1)
    return dict(
        out=out,
        times={k: np.asarray(v) for k, v in times.items()},
        seen_frac=float(np.mean(seen_frac)),
        identities=len(id_map),
    )


def run(
    act,
    ctrl,
    seeds,
    noise: str = "none",
    first_s: float = 30.0,
    next_s: float = 15.0,
    settle_s: float = 5.0,
    video=None,
    title: str = "",
    log=print,
) -> tuple[list[dict], list[dict]]:
    """Vision-in-the-loop rows and state-feedback rows on the same starts (`reset(key(seed))` split as below)
    and the same shortened schedule (first_s, next_s, next_s seconds).  Loop-rate fields: loop_hz_median
    (1 / median seconds per control step: render + track + control), and the stages' medians in ms."""
    import jax

    from fishjax.formation import env as E
    from fishjax.formation import evaluate as V
    from fishjax.track.pipeline import build_tracker
    from fishjax.track.tracker import TrackerConfig

    params = vision_params(noise, first_s, next_s)
    outs, times, seen = [], [], []
    for i, seed in enumerate(seeds):
        tracker = build_tracker(cfg=TrackerConfig(robots=params.n_robots))
        t0 = time.perf_counter()
        r = run_start(act, ctrl, seed, params, tracker, video=video if i == 0 else None, title=title)
        log(
            f"start {seed}: {r['out']['phase'].shape[1]} steps in {time.perf_counter() - t0:.0f} s, median loop "
            f"{1.0 / np.median(r['times']['total']):.1f} Hz, robots seen {100 * r['seen_frac']:.1f} %, identities {r['identities']}"
        )
        outs.append(r["out"])
        times.append(r["times"])
        seen.append(r["seen_frac"])
    out = {k: np.concatenate([o[k] for o in outs]) for k in outs[0]}
    tt = {k: np.concatenate([t[k][5:] for t in times]) for k in times[0]}  # the first steps compile
    extra = dict(
        loop_hz_median=float(1.0 / np.median(tt["total"])),
        loop_ms_median=1e3 * float(np.median(tt["total"])),
        render_ms_median=1e3 * float(np.median(tt["render"])),
        track_ms_median=1e3 * float(np.median(tt["track"])),
        control_ms_median=1e3 * float(np.median(tt["control"])),
        robots_seen_frac=float(np.mean(seen)),
        n_starts=len(seeds),
        schedule_s=[first_s, next_s, next_s],
        settle_s=settle_s,
    )
    rows = [
        dict(controller=title, noise=noise, observation="vision", **r, **extra)
        for r in V.phase_metrics(out, params, settle_s=settle_s)
    ]
    # State feedback, same starts: the rollout's keys are split from key(seed) as run_start splits them.
    p_sf = E.make_params(noise, eval_schedule=True, first_phase_s=(first_s, first_s), next_phase_s=(next_s, next_s))
    ref = []
    for pp, obs_name in ((params, "true_pose"), (p_sf, "state_noise")):
        o = V.rollout(jax.numpy.stack([jax.random.key(s) for s in seeds]), pp, ctrl, act, V.episode_steps(pp))
        o = {k: np.asarray(v) for k, v in o.items()}
        ref += [
            dict(controller=title, noise=noise, observation=obs_name, n_starts=len(seeds), **r)
            for r in V.phase_metrics(o, pp, settle_s=settle_s)
        ]
    return rows, ref
