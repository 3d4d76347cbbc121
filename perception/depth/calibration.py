"""Relative depth (REV) to metres: the paper's second-order polynomial, fitted with numpy.

The paper measured distances to COCO objects with a laser rangefinder and
fitted ``metres = a * rev**2 + b * rev + c`` (RMSE 1.2 m).  We fit the same
polynomial by least squares (``numpy.polyfit``) from a CSV of
``rev,metres`` pairs and report the RMSE, so the number a user quotes is
measured on their data.
"""

from __future__ import annotations

import csv
import json
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np


class CalibrationError(ValueError):
    """The calibration data or file cannot be used; the message says why."""


@dataclass(frozen=True)
class DepthCalibration:
    """``metres = a rev^2 + b rev + c``; coefficients highest power first, as numpy.polyfit returns them."""

    coefficients: tuple[float, float, float]
    rmse_m: float = float("nan")
    samples: int = 0
    min_m: float = 0.05
    max_m: float = 200.0

    def to_metres(self, rev: np.ndarray) -> np.ndarray:
        """Metric depth, clipped to [min_m, max_m]; NaN stays NaN."""
        out = np.polyval(np.asarray(self.coefficients, dtype=np.float64), np.asarray(rev, dtype=np.float64))
        return np.clip(out, self.min_m, self.max_m).astype(np.float32)

    def to_json(self) -> dict:
        return {"model": "metres = a*rev^2 + b*rev + c", "a": self.coefficients[0], "b": self.coefficients[1],
                "c": self.coefficients[2], "rmse_m": self.rmse_m, "samples": self.samples}

    def save(self, path: Path | str) -> None:
        Path(path).write_text(json.dumps(self.to_json(), indent=2) + "\n")

    @classmethod
    def load(cls, path: Path | str) -> DepthCalibration:
        p = Path(path)
        if not p.is_file():
            raise CalibrationError(f"calibration file not found: {p}")
        try:
            data = json.loads(p.read_text())
            coeffs = (float(data["a"]), float(data["b"]), float(data["c"]))
        except (ValueError, KeyError, TypeError) as exc:
            raise CalibrationError(f"{p} is not a depth calibration (needs JSON with a, b, c): {exc}") from exc
        if not all(math.isfinite(c) for c in coeffs):
            raise CalibrationError(f"{p} has non-finite coefficients {coeffs}")
        return cls(coeffs, float(data.get("rmse_m", float("nan"))), int(data.get("samples", 0)))


def fit_depth_calibration(rev: np.ndarray, metres: np.ndarray) -> DepthCalibration:
    """Least-squares second-order fit of metres against REV; RMSE of the fit's residuals."""
    x = np.asarray(rev, dtype=float).ravel()
    y = np.asarray(metres, dtype=float).ravel()
    if x.shape != y.shape:
        raise CalibrationError(f"rev and metres differ in length ({x.size} vs {y.size})")
    ok = np.isfinite(x) & np.isfinite(y)
    if not ok.all():
        raise CalibrationError(f"{int((~ok).sum())} sample(s) are not finite numbers")
    if x.size < 3:
        raise CalibrationError(f"need at least 3 samples for a second-order fit, got {x.size}")
    if np.unique(x).size < 3:
        raise CalibrationError("need at least 3 distinct REV values for a second-order fit")
    if np.any(y <= 0):
        raise CalibrationError("measured distances must be positive metres")
    coeffs = np.polyfit(x, y, 2)
    rmse = float(np.sqrt(np.mean((np.polyval(coeffs, x) - y) ** 2)))
    return DepthCalibration((float(coeffs[0]), float(coeffs[1]), float(coeffs[2])), rmse, int(x.size))


def read_calibration_csv(path: Path | str) -> tuple[np.ndarray, np.ndarray]:
    """Read ``rev,metres`` rows (a header row naming them is allowed; extra columns ignored)."""
    p = Path(path)
    if not p.is_file():
        raise CalibrationError(f"CSV file not found: {p}")
    revs, metres = [], []
    with p.open(newline="") as fh:
        for line_no, row in enumerate(csv.reader(fh), start=1):
            if not row or all(not c.strip() for c in row) or row[0].lstrip().startswith("#"):
                continue
            if len(row) < 2:
                raise CalibrationError(f"{p}:{line_no}: expected two columns rev,metres, got {row!r}")
            try:
                r, m = float(row[0]), float(row[1])
            except ValueError:
                if line_no == 1:
                    continue  # header
                raise CalibrationError(f"{p}:{line_no}: not numbers: {row[:2]!r}") from None
            revs.append(r)
            metres.append(m)
    if not revs:
        raise CalibrationError(f"{p} has no data rows (expected rev,metres)")
    return np.array(revs), np.array(metres)
