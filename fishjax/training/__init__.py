"""Training infrastructure shared by TAB and IOL: checkpoints, logs, progress, data parallelism."""
