"""buddydrone perception: the paper's local planner (Algorithms 1-3) and its backends.

Where things are:

* ``types``: ``Detection``, ``Observation``, ``LocalDecision`` (the data).
* ``local_planner``: Algorithms 1-3, ``PlannerConfig``, ``LocalPlanner``.
* ``smoothing``: hysteresis so the cue does not flicker.
* ``tracking``: ByteTrack (``trackers``), the VIP's tracker, approach rates.
* ``detectors``: Yolo-Fastest (cv2.dnn), ONNX YOLOv8, ultralytics, hazard vest.
* ``depth``: ground plane, PyDNet (LiteRT), MiDaS (ONNX), REV-to-metres calibration.
* ``segmentation``: walkable-surface masks from an ONNX model.
* ``camera``: the pinhole camera model (the sensor; the band and the simulator read it here).
* ``vip_model``: the paper's model of the VIP (h'', x, t_detect, t_react, w, d'), read by every layer.
* ``pipeline``: the backends chosen by name, frame in, decision out (``synthetic`` backends read a
  ``types.SimulatedFrame``'s ground truth; the simulator implements it).
* ``annotate``: frames in the paper's colours.
"""
