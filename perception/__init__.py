"""buddydrone perception: the paper's local planner (Algorithms 1-3) and its backends.

Where things are:

* ``types``: ``Detection``, ``Observation``, ``LocalDecision`` (the data).
* ``local_planner``: Algorithms 1-3, ``PlannerConfig``, ``LocalPlanner``.
* ``smoothing``: hysteresis so the cue does not flicker.
* ``tracking``: ByteTrack (``trackers``), the VIP's tracker, approach rates.
* ``detectors``: Yolo-Fastest (cv2.dnn), ONNX YOLOv8, ultralytics, hazard vest.
* ``depth``: ground plane, PyDNet (LiteRT), MiDaS (ONNX), REV-to-metres calibration.
* ``segmentation``: walkable-surface masks from an ONNX model.
* ``synthetic``: backends that read ``sitl.camera`` ground truth.
* ``pipeline``: the backends chosen by name, frame in, decision out.
* ``annotate``: frames in the paper's colours.
* ``perceive_cli``, ``calibrate_cli``: ``buddydrone perceive`` and ``calibrate-depth``.
"""
