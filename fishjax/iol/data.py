"""Keypoint tracks for IOL: simulated in JAX (training) or read from COCO video files (evaluation).

A *track* is one robot's keypoints over consecutive frames: ``xy_px (F, 3, 2)`` head, body, tail in
native 752x480 pixels and ``visible (F, 3)``.  Collections are stacked on a leading robot axis.

Training tracks come straight from the simulator (``fishjax.sim``: `world.rollout` + the scripted
swimming of `behaviour`), seen through a random camera per world (`fishjax.render.camera`), exactly
the geometry `fishjax synth` draws, without the cost of rendering: ~10^5 frames per second here,
against ~50 rendered frames per second.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

IMAGE_WH = (752, 480)
_CHUNK_STEPS = 100
_WORLD_BATCH = 32


def _keypoints(traj, params):
    """(steps, R, 3, 2) head/body/tail metres of every step of a trajectory."""
    import jax

    from fishjax.sim import world

    return jax.vmap(lambda st: world.keypoints(st, params))(traj)


def _simulator(n_slots: int):
    """Jitted (init, advance) for worlds of n_slots robots; advance returns keypoints (m)."""
    from fishjax.sim.behaviour import scripted_simulator

    return scripted_simulator(n_slots, _CHUNK_STEPS, _keypoints)


def simulate_tracks(
    seed: int,
    n_worlds: int,
    n_frames: int,
    robots=(1, 7),
    n_slots: int = 7,
    warmup_steps: int = 100,
    progress: bool = False,
) -> np.ndarray:
    """Tracks of every robot of `n_worlds` simulated worlds, in pixels of a random camera per world.

    Args:
      seed: everything (robot counts, worlds, cameras) follows from it.
      n_worlds: independent worlds; each has a robot count drawn uniformly from `robots` (inclusive)
        among `n_slots` slots (the robots collide with each other as in `fishjax synth`).
      n_frames: frames kept per track, after `warmup_steps` steps of swimming (25 fps).
    Returns:
      float32 (n_tracks, n_frames, 3, 2) head/body/tail pixels; n_tracks = sum of the robot counts.
    """
    import jax

    from fishjax.render.camera import random_camera

    rng = np.random.default_rng(seed)
    n_alive = rng.integers(robots[0], robots[1] + 1, n_worlds)
    cameras = [random_camera(rng) for _ in range(n_worlds)]
    init, advance = _simulator(n_slots)
    n_steps = warmup_steps + n_frames
    n_chunks = -(-n_steps // _CHUNK_STEPS)
    key = jax.random.key(seed)
    tracks = []
    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=n_worlds * n_steps, unit="frame", desc="simulate", unit_scale=True)
    for w0 in range(0, n_worlds, _WORLD_BATCH):
        idx = np.arange(w0, w0 + _WORLD_BATCH)
        alive = np.where(idx < n_worlds, n_alive[np.minimum(idx, n_worlds - 1)], 1).astype(np.int32)
        key, key_init = jax.random.split(key)
        s, b = init(jax.random.split(key_init, _WORLD_BATCH), alive)
        chunks = []
        for _ in range(n_chunks):
            key, key_chunk = jax.random.split(key)
            s, b, kps = advance(jax.random.split(key_chunk, _WORLD_BATCH), s, b)
            chunks.append(np.asarray(kps))
            if bar is not None:
                bar.update(int(min(_WORLD_BATCH, n_worlds - w0)) * _CHUNK_STEPS)
        kps_m = np.concatenate(chunks, axis=1)[:, warmup_steps:n_steps]  # (batch, F, R, 3, 2)
        for i, w in enumerate(idx):
            if w < n_worlds:
                px = cameras[w].to_px(kps_m[i, :, : alive[i]])  # (F, n_alive, 3, 2)
                tracks.append(np.moveaxis(px, 1, 0))
    if bar is not None:
        bar.close()
    return np.concatenate(tracks, axis=0).astype(np.float32)


def cached_tracks(path, **kwargs) -> np.ndarray:
    """`simulate_tracks(**kwargs)` saved to / loaded from `path` (.npy) so reruns and resumes skip it."""
    path = Path(path)
    if path.exists():
        return np.load(path)
    tracks = simulate_tracks(**kwargs)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(".tmp.npy")
    np.save(tmp, tracks)
    tmp.replace(path)
    return tracks


def tracks_from_coco(json_path) -> dict:
    """One video's labelled tracks from a COCO video file (frames in playback order).

    Identities are the annotations' `track_id` (fishjax synthetic videos); files without them (the
    real dataset) are linked frame to frame by Hungarian matching of body points.

    Returns a dict of numpy arrays, R = robots (identities), F = frames:
      xy_px (R, F, 3, 2) float32 pixels (0 where the robot has no annotation);
      visible (R, F, 3) bool, the label's v > 0;
      present (R, F) bool, the robot is annotated in the frame;
      track_ids (R,) int64; file_names (F,) str.
    """
    from fishjax.data.coco import load_coco, video_frames

    frames = video_frames(load_coco(json_path))
    ids_per_frame = [s.track_ids for s in frames]
    if any(len(t) and (t < 0).any() for t in ids_per_frame):
        ids_per_frame = _link_by_body(frames)
    track_ids = np.unique(np.concatenate([t for t in ids_per_frame if len(t)] or [np.zeros(0, np.int64)]))
    row = {int(t): i for i, t in enumerate(track_ids)}
    n_r, n_f = len(track_ids), len(frames)
    xy = np.zeros((n_r, n_f, 3, 2), np.float32)
    vis = np.zeros((n_r, n_f, 3), bool)
    present = np.zeros((n_r, n_f), bool)
    for f, (s, ids) in enumerate(zip(frames, ids_per_frame)):
        for k, tid in enumerate(ids):
            r = row[int(tid)]
            xy[r, f] = s.keypoints[k, :, :2]
            vis[r, f] = s.keypoints[k, :, 2] > 0
            present[r, f] = True
    return dict(
        xy_px=xy,
        visible=vis,
        present=present,
        track_ids=track_ids.astype(np.int64),
        file_names=np.array([s.file_name for s in frames]),
    )


def _link_by_body(frames, max_jump_px: float = 40.0) -> list[np.ndarray]:
    """Identities for files without track_id: each robot takes the nearest body point of the last frame."""
    from scipy.optimize import linear_sum_assignment

    out, last, next_id = [], np.zeros((0, 2)), 0
    last_ids = np.zeros(0, np.int64)
    for s in frames:
        body = s.keypoints[:, 1, :2]
        ids = np.full(len(body), -1, np.int64)
        if len(body) and len(last):
            d = np.linalg.norm(body[:, None] - last[None], axis=-1)
            rows, cols = linear_sum_assignment(d)
            ok = d[rows, cols] <= max_jump_px
            ids[rows[ok]] = last_ids[cols[ok]]
        for i in np.flatnonzero(ids < 0):
            ids[i], next_id = next_id, next_id + 1
        out.append(ids)
        last, last_ids = body, ids
    return out
