"""Models.  Outside this package the code sees only `make_tab(config)` -> `init` / `apply` (tab.py).

from fishjax.models import TABConfig, make_tab, param_groups, fit_anchors
"""

from fishjax.models.anchors import DEFAULT_ANCHORS, fit_anchors
from fishjax.models.tab import PRESETS, TABConfig, TABModel, make_tab, param_groups

__all__ = ["DEFAULT_ANCHORS", "PRESETS", "TABConfig", "TABModel", "fit_anchors", "make_tab", "param_groups"]
