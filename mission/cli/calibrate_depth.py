"""``buddydrone calibrate-depth CSV``: fit the REV-to-metres polynomial and report its RMSE.

The CSV holds ``rev,metres`` rows: the depth network's relative value at a
point and the distance measured to it (the paper used a laser rangefinder
and COCO objects).  Prints the coefficients and the RMSE, writes the JSON
that ``buddydrone perceive --depth-calibration`` reads, and a PNG of the fit.
"""

from __future__ import annotations

import argparse
import math
from pathlib import Path

import numpy as np

from mission.cli import UserError


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("csv", help="CSV of rev,metres pairs (header optional)")
    parser.add_argument("--out", default=None, help="calibration JSON to write (default: CSV name with .calibration.json)")
    parser.add_argument("--plot", default=None, help="PNG of the fit (default: beside the JSON; 'none' to skip)")


def run(args: argparse.Namespace) -> int:
    from perception.depth.calibration import CalibrationError, fit_depth_calibration, read_calibration_csv

    try:
        rev, metres = read_calibration_csv(args.csv)
        calib = fit_depth_calibration(rev, metres)
    except CalibrationError as exc:
        raise UserError(str(exc), 3 if "not found" in str(exc) else 2) from None
    if not all(math.isfinite(c) for c in calib.coefficients):
        raise UserError("the fit did not converge to finite coefficients; check the data")
    csv_path = Path(args.csv)
    out = Path(args.out) if args.out else csv_path.with_suffix(".calibration.json")
    try:
        calib.save(out)
    except OSError as exc:
        raise UserError(f"cannot write {out}: {exc.strerror}", 3) from None
    a, b, c = calib.coefficients
    print(f"metres = {a:.6g} * rev^2 + {b:.6g} * rev + {c:.6g}")
    print(f"RMSE {calib.rmse_m:.3f} m over {calib.samples} samples; wrote {out}")
    if (args.plot or "").lower() != "none":
        plot = Path(args.plot) if args.plot else out.with_suffix(".png")
        _plot(rev, metres, calib, plot)
        print(f"plot: {plot}")
    return 0


def _plot(rev: np.ndarray, metres: np.ndarray, calib, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6, 4))
    ax.scatter(rev, metres, s=12, label="measured")
    xs = np.linspace(float(np.min(rev)), float(np.max(rev)), 200)
    ax.plot(xs, np.polyval(calib.coefficients, xs), "r-", label=f"2nd-order fit, RMSE {calib.rmse_m:.2f} m")
    ax.set_xlabel("relative depth value (REV)")
    ax.set_ylabel("distance (m)")
    ax.legend()
    ax.grid(alpha=0.3)
    fig.tight_layout()
    try:
        fig.savefig(path, dpi=110)
    except OSError as exc:
        raise UserError(f"cannot write {path}: {exc.strerror}", 3) from None
    finally:
        plt.close(fig)
