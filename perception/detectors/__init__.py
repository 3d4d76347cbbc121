"""Detection backends: each turns a BGR frame into a list of ``Detection``.

``make_detector(name)`` picks one by configuration name; see ``registry``.
"""

from perception.detectors.base import COCO_TO_KIND, Detector, ModelFileMissing, coco_kind, nms_xyxy

__all__ = ["COCO_TO_KIND", "Detector", "ModelFileMissing", "coco_kind", "nms_xyxy"]
