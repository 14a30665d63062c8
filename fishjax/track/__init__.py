"""Tracking (the paper's Fig. 5): TAB on whole frames or ROI crops, IOL predictions, identities.

Modules: detector (TAB whole-frame / ROI batch, label-driven stand-in), tracker (association and
identities), sources (video, folder, COCO json, camera), pipeline (`fishjax track`), evaluate
(`fishjax eval track`), render (overlay mp4), bench (`fishjax bench track`), cli (the parsers).
Importing this package imports nothing heavy.
"""
