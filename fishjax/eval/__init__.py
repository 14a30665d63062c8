"""Evaluation, scored the same way for every system (DESIGN.md, "Evaluation protocol").

Importing this package is cheap (numpy only): pycocotools and scipy load when an evaluation runs.
"""

from fishjax.eval.pose import MATCH_PX, MAX_DETS, PCK_PX, SIGMA, evaluate_pose, format_report, match_image, oks

__all__ = ["MATCH_PX", "MAX_DETS", "PCK_PX", "SIGMA", "evaluate_pose", "format_report", "match_image", "oks"]
