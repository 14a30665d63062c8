"""Write a TAB weights file that runs the same network at another input size (anchors and robot
length rescaled: `fishjax.tab.predict.at_input_size`).  Stage 5's weights exported at 448x288 are
where stage 9 of experiments/tab/bundled.py starts:

    python experiments/tab/export_at_input.py --weights W/runs/stage05/tab_weights.msgpack \
        --input-hw 288 448 --out W/runs/stage05/tab_weights_448.msgpack

The sweep behind the choice (each size exported to /tmp and scored with experiments/tab/evaluate.py):

    for hw in "288 416" "288 448" "320 480"; do
      python experiments/tab/export_at_input.py --weights W/runs/stage05/tab_weights.msgpack --input-hw $hw --out /tmp/tab_${hw/ /x}.msgpack
      python experiments/tab/evaluate.py --weights /tmp/tab_${hw/ /x}.msgpack --no-real
    done

Expected (stage 5; AP on all / touching / apart frames, 300 unseen stills of seed 7):
416: 0.923 / 0.846 / 0.982; 448: 0.933 / 0.865 / 0.984; 480: 0.934 / 0.867 / 0.984.
"""

from __future__ import annotations

import argparse
import types
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument(
        "--weights",
        default=str(ROOT / "fishjax" / "weights" / "tab.msgpack"),
        help="a TAB weights file or training workdir (default: the bundled weights)",
    )
    p.add_argument("--input-hw", type=int, nargs=2, required=True, metavar=("H", "W"))
    p.add_argument("--out", required=True)
    args = p.parse_args()
    from fishjax.tab.predict import at_input_size
    from fishjax.tab.weights import export_weights, load_weights

    model_cfg, variables = load_weights(args.weights)
    scaled = at_input_size(model_cfg, args.input_hw)
    state = types.SimpleNamespace(params=variables["params"], batch_stats=variables["batch_stats"])
    out = export_weights(state, scaled, args.out)
    print(
        f"{args.weights} ({model_cfg.input_hw[1]}x{model_cfg.input_hw[0]}) -> {out} "
        f"({scaled.input_hw[1]}x{scaled.input_hw[0]}, robot length {scaled.robot_length_px:.1f} px)"
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
