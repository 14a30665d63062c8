"""Baselines the paper compares TAB-IOL with (issue 28).

Modules: template (double-template matching of the rigid head with a first-order Kalman filter,
started from the first frame's labels: the paper's traditional system of Figs. 9 and 10).
Importing this package imports nothing heavy.
"""
