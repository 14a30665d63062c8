"""Demo video: the three robots forming the three triangles in turn, drawn by the simulator's renderer.

`write_demo(out_mp4, controller, noise, seed)` runs one start of the evaluation schedule, renders every
`frame_step`-th control step with `fishjax.render.scene` (circle and target drawn, the formation's
desired slots shown as ticks, the errors written in the corner) and writes an mp4 (OpenCV mp4v) and a
PNG of the errors over time beside it.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np


def errors_figure(out, params, title: str = "", world: int = 0):
    """Radius and gap error of every robot over time, one world of a rollout (`evaluate.rollout`
    output: errors (W, T, R), phase (W, T)), phase switches dashed: a matplotlib Figure."""
    import matplotlib.pyplot as plt

    from fishjax.formation import env as E

    dt = params.world.dt_s
    er = np.asarray(out["radius_err_m"])[world]
    eg = np.rad2deg(np.asarray(out["gap_err_rad"]))[world]
    phase = np.asarray(out["phase"])[world]
    t = (np.arange(er.shape[0]) + 1) * dt
    fig, axes = plt.subplots(2, 1, figsize=(9, 4.6), sharex=True)
    for k in range(er.shape[1]):
        axes[0].plot(t, 100 * er[:, k], lw=0.9, label=f"robot {k}")
        axes[1].plot(t, eg[:, k], lw=0.9, label=f"robot {k}")
    axes[0].set(ylabel="radius error (cm)", ylim=(-15, 15), title=title)
    axes[1].set(ylabel="gap error (deg)", ylim=(-30, 30), xlabel="time (s)")
    for ax in axes:
        for p in range(1, E.N_PHASES):
            ax.axvline(t[np.argmax(phase == p)], color="k", lw=0.6, ls="--")
        ax.grid(alpha=0.3)
    for p in range(E.N_PHASES):
        idx = np.nonzero(phase == p)[0]
        axes[0].text(t[idx[0]] + 0.5, 12, E.FORMATIONS[p], fontsize=8)
    axes[0].legend(fontsize=7, loc="lower right")
    fig.tight_layout()
    return fig


def _errors_png(out_png, out, params, title):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig = errors_figure(out, params, title)
    fig.savefig(out_png, dpi=90)
    plt.close(fig)
    return Path(out_png)


def write_demo(out_mp4, act, ctrl, noise: str = "none", seed: int = 0, frame_step: int = 1, title: str = "") -> dict:
    """Write the demo mp4 and `<out>_errors.png`.  Returns {"video", "errors_png", "frames", "seconds"}."""
    import cv2
    import jax

    from fishjax.formation import env as E
    from fishjax.formation import evaluate as V
    from fishjax.formation.types import GAPS_DEG
    from fishjax.render import scene as sc
    from fishjax.render.camera import Camera
    from fishjax.render.geometry import geometry_m

    params = E.make_params(noise, eval_schedule=True)
    n_steps = V.episode_steps(params)
    out = V.rollout(jax.random.split(jax.random.key(seed), 1), params, ctrl, act, n_steps, record_pose=True)
    out = {k: np.asarray(v) for k, v in out.items()}
    geom = geometry_m(out["pos"][0], out["head"][0], out["joints"][0])  # (T, R, k, 2)
    geom = {k: np.asarray(v) for k, v in geom.items()}
    scene = sc.make_scene(np.random.default_rng(seed), params.n_robots, camera=Camera())
    cam = scene.camera
    centre_px = cam.to_px(np.asarray(params.centre_m))
    r_px = params.radius_m * cam.px_per_m
    out_mp4 = Path(out_mp4)
    out_mp4.parent.mkdir(parents=True, exist_ok=True)
    fps = 25.0 / frame_step
    writer = cv2.VideoWriter(str(out_mp4), cv2.VideoWriter_fourcc(*"mp4v"), fps, (sc.IMAGE_W, sc.IMAGE_H))
    if not writer.isOpened():
        raise ValueError(f"{out_mp4}: OpenCV cannot write an mp4 here")
    alive = np.ones(params.n_robots, bool)
    sh = 4
    frames = 0
    for t in range(0, n_steps, frame_step):
        g = sc.to_pixels({k: v[t] for k, v in geom.items()}, cam, alive)
        img = sc.water(scene, t)
        c = tuple(int(round(v * (1 << sh))) for v in centre_px)
        cv2.circle(img, c, int(round(r_px * (1 << sh))), (235, 235, 235), 1, cv2.LINE_AA, sh)
        cv2.drawMarker(img, tuple(int(v) for v in centre_px), (60, 255, 60), cv2.MARKER_CROSS, 14, 2)
        sc.draw_robots(img, scene, g)
        img = sc.finish(img, scene, t)
        p = int(out["phase"][0, t])
        er, eg = out["radius_err_m"][0, t], np.rad2deg(out["gap_err_rad"][0, t])
        lines = [
            f"{title} noise={noise}  t={(t + 1) * params.world.dt_s:5.1f} s",
            f"{E.FORMATIONS[p]} gaps {'/'.join(str(int(x)) for x in GAPS_DEG[p])} deg",
            f"worst |radius err| {100 * np.abs(er).max():4.1f} cm  worst |gap err| {np.abs(eg).max():5.1f} deg",
        ]
        for i, line in enumerate(lines):
            cv2.putText(img, line, (70, 16 + 15 * i), cv2.FONT_HERSHEY_SIMPLEX, 0.42, (255, 255, 255), 1, cv2.LINE_AA)
        writer.write(img)
        frames += 1
    writer.release()
    png = _errors_png(
        out_mp4.with_name(out_mp4.stem + "_errors.png"), out, params, f"{title} (noise {noise}, seed {seed})"
    )
    return {"video": str(out_mp4), "errors_png": str(png), "frames": frames, "seconds": n_steps * params.world.dt_s}
