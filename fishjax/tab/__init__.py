"""TAB: training, inference and parsing of the pose estimator (models in fishjax.models.tab)."""
