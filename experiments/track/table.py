"""Print the README's tracking-scores table from the files `run_all.sh` writes.

    python experiments/track/table.py            # markdown table of results/eval_*.json and bench_*.json

Each row is one `fishjax eval track --json` file; a reversed row is one whose reported head is nearer
the true tail than the true head (`fishjax.track.evaluate.heading_swaps`).
"""

from __future__ import annotations

import json
from pathlib import Path

RESULTS = Path(__file__).resolve().parent / "results"

# (file, what the video is): the order of run_all.sh
VIDEOS = [
    ("eval_seed101.json", "seed 101, 200 frames, 5 robots"),
    ("eval_seed201.json", "seed 201, 200 frames, 5 robots"),
    ("eval_seed202.json", "seed 202, 200 frames, 5 robots"),
    ("eval_seed203.json", "seed 203, 200 frames, 5 robots"),
    ("eval_seed101_free.json", "seed 101, 200 frames, N unknown"),
    ("eval_long5_s301.json", "seed 301, 1500 frames, 5 robots"),
    ("eval_long8_s302.json", "seed 302, 1500 frames, 8 robots"),
    ("bench_track_1500_r8.json", "`bench track --frames 1500 --robots 8` (seed 101)"),
]


def row(name: str, what: str) -> str | None:
    path = RESULTS / name
    if not path.exists():
        return None
    d = json.loads(path.read_text())
    rmse = " / ".join(f"{d[f'rmse_{k}']:.2f}" for k in ("head", "body", "tail"))
    swapped = f"{d['swapped_rows']} ({d['swapped_rows_after_1s']})"
    cells = [what, f"{d['mota']:.4f}", f"{d['idf1']:.4f}", str(d["id_switches"]), rmse, swapped]
    cells += [str(d["longest_swapped_run"]), name]
    return "| " + " | ".join(cells) + " |"


def main() -> int:
    print(
        "| video | MOTA | IDF1 | ID sw | RMSE head / body / tail px | reversed rows (after 1 s) | longest run | file |"
    )
    print("|---|---|---|---|---|---|---|---|")
    for name, what in VIDEOS:
        line = row(name, what)
        if line:
            print(line)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
