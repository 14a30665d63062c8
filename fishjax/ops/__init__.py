"""Parameter-free array code for TAB: heatmap / PAF targets and peaks, boxes, robot parsing.

- :mod:`fishjax.ops.heatmaps`: keypoint heatmaps, part affinity fields, sub-pixel peaks.
- :mod:`fishjax.ops.boxes`: IoU, YOLOv3 targets and decoding, NMS.
- :mod:`fishjax.ops.grouping`: limb scores and grouping peaks into robots inside detected boxes.

Everything is in input (network) pixels, integer = pixel centre. Submodules are not imported here
so that importing :mod:`fishjax.ops` stays cheap.
"""
