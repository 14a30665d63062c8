"""Run logs: JSON lines, a loss-curve PNG, and a progress bar with loss, rate and ETA."""

from __future__ import annotations

import json
import time
from pathlib import Path


class RunLog:
    """Append-only JSON-lines log at workdir/log.jsonl (kept across resumed runs)."""

    def __init__(self, workdir):
        self.path = Path(workdir) / "log.jsonl"
        self.path.parent.mkdir(parents=True, exist_ok=True)

    def write(self, **record):
        record.setdefault("time", round(time.time(), 3))
        with self.path.open("a") as f:
            f.write(json.dumps(record, sort_keys=True) + "\n")

    def drop_after(self, step: int) -> int:
        """Drop the records of steps after `step` (those a killed run logged after its last
        checkpoint, which a resumed run logs again); returns how many.  Written to a new file
        that replaces the old one, so a kill meanwhile leaves one or the other."""
        if not self.path.exists():
            return 0
        lines = [line for line in self.path.read_text().splitlines() if line.strip()]
        keep = [line for line in lines if not (json.loads(line).get("step") or 0) > step]
        if len(keep) < len(lines):
            tmp = self.path.with_name(self.path.name + ".tmp")
            tmp.write_text("".join(line + "\n" for line in keep))
            tmp.replace(self.path)
        return len(lines) - len(keep)

    def records(self, kind: str | None = None) -> list[dict]:
        if not self.path.exists():
            return []
        out = [json.loads(line) for line in self.path.read_text().splitlines() if line.strip()]
        return [r for r in out if kind is None or r.get("kind") == kind]


def plot_curves(log: RunLog, out_png, keys=("loss",), title: str = "") -> Path | None:
    """Train curves (log scale) and, when present, eval metrics against step; returns the PNG path."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    train, evals = log.records("train"), log.records("eval")
    if not train:
        return None
    eval_keys = sorted(
        {k for r in evals for k, v in r.items() if k not in ("kind", "step", "time") and isinstance(v, (int, float))}
    )
    fig, axes = plt.subplots(1, 2 if eval_keys else 1, figsize=(11 if eval_keys else 7, 4), squeeze=False)
    ax = axes[0, 0]
    for key in keys:
        pts = [(r["step"], r[key]) for r in train if key in r]
        if pts:
            ax.plot(*zip(*pts), label=key, lw=1)
    ax.set(xlabel="step", yscale="log", title=title or "training loss")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    if eval_keys:
        ax = axes[0, 1]
        for key in eval_keys:
            pts = [(r["step"], r[key]) for r in evals if key in r]
            ax.plot(*zip(*pts), "o-", label=key, ms=3)
        ax.set(xlabel="step", title="evaluation")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)
    fig.tight_layout()
    out_png = Path(out_png)
    fig.savefig(out_png, dpi=110)
    plt.close(fig)
    return out_png


def progress(total: int, initial: int, desc: str, unit: str = "step", disable: bool = False):
    """A tqdm bar that starts at `initial` (resumed runs) and shows rate and ETA."""
    from tqdm import tqdm

    return tqdm(total=total, initial=initial, desc=desc, unit=unit, disable=disable, dynamic_ncols=True, smoothing=0.1)
