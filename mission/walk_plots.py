"""Report pictures of a guided walk over time: the drone in the camera band, the VIP's clearance.

Why these two: the band (``controllers.geometry``) is the promise that the
camera sees the VIP and the way ahead, and the clearance is what the warnings
are for; a walk's report should show *when* either was broken, not only the
shares in ``walk.json``.

Both functions draw with matplotlib's object API on an Agg canvas (no
display, no pyplot state), write a PNG and return its path.  Inputs are
sample arrays of equal length; a sample with a NaN (or infinite) value in
any of its arrays is skipped.  Arrays of different lengths raise
:class:`ValueError` (a caller's bug); no usable sample at all gives an empty
but labelled picture that says so, because a walk that ended early still
writes its report.
"""

from __future__ import annotations

from collections import Counter
from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
from matplotlib.axes import Axes
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

if TYPE_CHECKING:
    from controllers.geometry import Band

IN_BAND_COLOUR = "tab:green"
OUTSIDE_COLOUR = "#d62728"
SETTLING_COLOUR = "#a0a0a0"
WARNING_COLOUR = "#ff7f0e"
NO_SAMPLES = "no samples with finite values"

OUTSIDE_BAND_GID = "outside_band"
"""``gid`` of the artists marking out-of-band samples (one point per sample), for whoever inspects the figure."""
COLLISIONS_GID = "collisions"
"""``gid`` of the artist marking collisions (one point per collision)."""
WARNINGS_GID = "warnings"


def _samples(*columns: Sequence[float], names: Sequence[str]) -> tuple[list[np.ndarray], np.ndarray]:
    """The columns as float arrays sorted by the first (time), rows without a finite time dropped; and which rows are usable.

    A row is usable when every value in it is finite.  The other rows stay in the arrays so
    that a line drawn through them breaks there (matplotlib leaves a gap at NaN) instead of
    bridging the missing stretch with a straight line.
    """
    arrays = [np.asarray(c, dtype=float).ravel() for c in columns]
    if len({a.size for a in arrays}) > 1:
        raise ValueError("need one value per sample in each of " + ", ".join(f"{n} ({a.size})" for n, a in zip(names, arrays)))
    timed = np.isfinite(arrays[0])
    order = np.argsort(arrays[0][timed], kind="stable")
    kept = [np.where(np.isfinite(a), a, np.nan)[timed][order] for a in arrays]
    usable = np.logical_and.reduce([np.isfinite(a) for a in kept])
    return kept, usable


def _new_figure(width_in: float, height_in: float) -> Figure:
    fig = Figure(figsize=(width_in, height_in), layout="constrained")
    FigureCanvasAgg(fig)
    return fig


def _say_empty(ax: Axes) -> None:
    ax.text(0.5, 0.5, NO_SAMPLES, transform=ax.transAxes, ha="center", va="center", fontsize=11, color="#606060")


# --- the band ---------------------------------------------------------------------------------------
def allowed_interval(band: Band, fixed: np.ndarray, free_axis: int) -> tuple[np.ndarray, np.ndarray]:
    """The band's allowed range of one coordinate with the other held at each value of ``fixed``.

    ``free_axis`` 0: the d range (metres) at each h' in ``fixed``; 1: the h' range at each d.
    Returns (low, high) arrays; both NaN where no value is allowed.  Because the band is
    convex, a sample (d, h') is in the band exactly when its d lies in the d range at its h'
    (and its h' in the h' range at its d), so the shading of both time panels agrees with
    ``Band.contains``.
    """
    fixed = np.asarray(fixed, dtype=float).ravel()
    a_free, a_fixed = band.a[:, free_axis], band.a[:, 1 - free_axis]
    rhs = band.b[None, :] - a_fixed[None, :] * fixed[:, None]  # rows: a_free * x <= rhs
    eps = 1e-12
    with np.errstate(divide="ignore", invalid="ignore"):
        bound = rhs / a_free[None, :]
    high = np.min(np.where(a_free[None, :] > eps, bound, np.inf), axis=1)
    low = np.max(np.where(a_free[None, :] < -eps, bound, -np.inf), axis=1)
    flat_broken = np.any((np.abs(a_free)[None, :] <= eps) & (rhs < -1e-9), axis=1)
    empty = flat_broken | (low > high)
    return np.where(empty, np.nan, low), np.where(empty, np.nan, high)


def _time_panel(ax: Axes, t: np.ndarray, value: np.ndarray, low: np.ndarray, high: np.ndarray, judged: np.ndarray,
                outside: np.ndarray, extent: tuple[float, float], target: float | None, what: str) -> None:
    """One coordinate over time: the allowed range at each sample shaded, the band's extent dashed, misses in red."""
    ok = np.isfinite(low) & np.isfinite(high)
    ax.fill_between(t, np.where(ok, low, np.nan), np.where(ok, high, np.nan), color=IN_BAND_COLOUR, alpha=0.2, lw=0,
                    label=f"allowed {what} at this sample's other coordinate")
    ax.axhline(extent[0], color=IN_BAND_COLOUR, ls="--", lw=0.8, label=f"band's {what} extent")
    ax.axhline(extent[1], color=IN_BAND_COLOUR, ls="--", lw=0.8)
    if target is not None:
        ax.axhline(target, color="black", ls=":", lw=0.8, label="largest-margin target")
    settling = ~judged & np.isfinite(value)
    ax.plot(t, np.where(settling, np.nan, value), "-", color="tab:blue", lw=1.0, label=what)
    if np.any(settling):
        ax.plot(t, np.where(settling, value, np.nan), "-", color=SETTLING_COLOUR, lw=1.0, label=f"{what} while settling")
    n_out, n_judged = int(outside.sum()), int(judged.sum())
    share = 100.0 * n_out / n_judged if n_judged else 0.0
    ax.plot(t[outside], value[outside], "o", color=OUTSIDE_COLOUR, ms=3, ls="none", gid=OUTSIDE_BAND_GID,
            label=f"outside the band: {n_out} of {n_judged} ({share:.1f} %)")
    shown = np.concatenate([value[np.isfinite(value)], [v for v in extent if np.isfinite(v)]])
    if shown.size:  # head room above the data for the legend
        low_y, high_y = float(shown.min()), float(shown.max())
        span = max(high_y - low_y, 1.0)
        ax.set_ylim(low_y - 0.05 * span, high_y + 0.45 * span)
    ax.grid(alpha=0.3)


def _plane_panel(ax: Axes, band: Band, d: np.ndarray, h: np.ndarray, t: np.ndarray, judged: np.ndarray, outside: np.ndarray) -> None:
    """The (d, h') plane: the band polygon, the samples coloured by time, misses in red, broken requirements listed."""
    verts = band.vertices()
    if len(verts):
        ax.fill(verts[:, 0], verts[:, 1], color=IN_BAND_COLOUR, alpha=0.25, label="band")
    target = band.largest_margin_point()
    if target is not None:
        ax.plot(target.distance_m, target.height_above_head_m, "*", color="black", ms=11, ls="none", label="target")
    if len(t):
        ax.plot(d[~judged], h[~judged], ".", color=SETTLING_COLOUR, ms=3, ls="none", label="settling (not judged)")
        points = ax.scatter(d[judged], h[judged], c=t[judged], s=6, cmap="viridis", zorder=3, label="samples (colour: time)")
        if np.any(judged):
            ax.figure.colorbar(points, ax=ax, label="time (s)", shrink=0.8)
        ax.plot(d[outside], h[outside], "x", color=OUTSIDE_COLOUR, ms=5, ls="none", zorder=4, gid=OUTSIDE_BAND_GID, label="outside the band")
        broken = Counter(name for di, hi in zip(d[outside], h[outside]) for name in band.violated(float(di), float(hi)))
        if broken:
            lines = [f"{name}: {count}" for name, count in broken.most_common(4)]
            ax.text(0.98, 0.02, "broken (samples):\n" + "\n".join(lines), transform=ax.transAxes, ha="right", va="bottom",
                    fontsize=7, bbox={"facecolor": "white", "alpha": 0.85, "edgecolor": "#c0c0c0"})
    else:
        _say_empty(ax)
    ax.set_aspect("equal", adjustable="datalim")
    ax.set_xlabel("d: horizontal distance behind the VIP (m)")
    ax.set_ylabel("h': height above the VIP's head (m)")
    ax.legend(fontsize=7, loc="upper left")
    ax.grid(alpha=0.3)


def plot_band_over_time(
    path: str | Path,
    time_s: Sequence[float],
    distance_m: Sequence[float],
    height_above_head_m: Sequence[float],
    band: Band,
    *,
    settled_at_s: float | None = None,
    title: str | None = None,
    dpi: int = 120,
) -> Path:
    """Where the drone sat relative to the camera band during the walk; write a PNG and return its path.

    What it shows, and why: two stacked time panels, d (horizontal distance behind the VIP, m)
    and h' (height above the VIP's head, m).  The band couples the two (how close the drone may
    be depends on how high it is), so each panel shades the range allowed *at that sample's
    other coordinate* (:func:`allowed_interval`): a sample is outside the band exactly when it
    leaves the shading, in both panels at once, and the panel it leaves by more shows which
    coordinate to blame.  Dashed lines give the band's overall extent, dotted the
    largest-margin target the follower aims at.  Beside them, the (d, h') plane with the band
    polygon and the samples coloured by time, the misses as red crosses and the requirements
    they broke (``Band.violated``) counted: the time panels say *when*, the plane says *why*.

    ``band``: ``controllers.geometry.derive_band(camera, vip, band_config)``; in/out is
    ``Band.contains``, the follower's own test.  ``settled_at_s``: before it the drone is still
    closing in behind the VIP; those samples are drawn grey and neither judged nor counted (as
    the guide's ``in_band_share``).  Points outside the band carry ``gid`` :data:`OUTSIDE_BAND_GID`.
    """
    path = Path(path)
    (t, d, h), usable = _samples(time_s, distance_m, height_above_head_m, names=("time_s", "distance_m", "height_above_head_m"))
    judged = usable & (t >= settled_at_s if settled_at_s is not None else True)
    inside = np.array([ok and band.contains(float(di), float(hi)) for ok, di, hi in zip(usable, d, h)], dtype=bool)
    outside = judged & ~inside
    verts = band.vertices()
    d_extent = (float(verts[:, 0].min()), float(verts[:, 0].max())) if len(verts) else (np.nan, np.nan)
    h_extent = (float(verts[:, 1].min()), float(verts[:, 1].max())) if len(verts) else (np.nan, np.nan)
    target = band.largest_margin_point()

    fig = _new_figure(14.0, 7.0)
    grid = fig.add_gridspec(2, 2, width_ratios=(2.0, 1.0))
    ax_d = fig.add_subplot(grid[0, 0])
    ax_h = fig.add_subplot(grid[1, 0], sharex=ax_d)
    ax_plane = fig.add_subplot(grid[:, 1])
    d_low, d_high = allowed_interval(band, h, free_axis=0)
    h_low, h_high = allowed_interval(band, d, free_axis=1)
    _time_panel(ax_d, t, d, d_low, d_high, judged, outside, d_extent, target.distance_m if target else None, "d")
    _time_panel(ax_h, t, h, h_low, h_high, judged, outside, h_extent, target.height_above_head_m if target else None, "h'")
    ax_d.set_ylabel("d: distance behind the VIP (m)")
    ax_h.set_ylabel("h': height above the head (m)")
    ax_h.set_xlabel("time (s)")
    for ax in (ax_d, ax_h):
        if settled_at_s is not None:
            ax.axvline(settled_at_s, color="black", lw=0.8, ls="-.", label="settled")
        if not usable.any():
            _say_empty(ax)
        ax.legend(fontsize=7, loc="upper left", ncols=3, framealpha=0.85)
    _plane_panel(ax_plane, band, d[usable], h[usable], t[usable], judged[usable], outside[usable])
    n_judged = int(judged.sum())
    share = f"{100.0 * (n_judged - int(outside.sum())) / n_judged:.1f} % of {n_judged} samples in the band" if n_judged else NO_SAMPLES
    fig.suptitle(title or f"Drone in the camera band: {share}" + (" after settling" if settled_at_s is not None and n_judged else ""))
    fig.savefig(path, dpi=dpi)
    return path


# --- the clearance ----------------------------------------------------------------------------------
def collision_runs(clearance_m: np.ndarray, collision_below_m: float) -> list[tuple[int, int]]:
    """(first, last) sample index of each run of consecutive samples at or under ``collision_below_m``: one collision each."""
    hit = np.concatenate([[False], np.asarray(clearance_m, dtype=float) <= collision_below_m, [False]])
    edges = np.flatnonzero(np.diff(hit.astype(np.int8)))
    return [(int(a), int(b) - 1) for a, b in zip(edges[::2], edges[1::2])]


def plot_clearance_over_time(
    path: str | Path,
    time_s: Sequence[float],
    clearance_m: Sequence[float],
    *,
    collision_below_m: float = 0.0,
    warnings_s: Sequence[float] = (),
    title: str | None = None,
    dpi: int = 120,
) -> Path:
    """The VIP's clearance to the nearest obstacle over the walk; write a PNG and return its path.

    What it shows, and why: clearance (metres) over time with a red line at 0 (touching);
    each collision (a run of consecutive samples at or under ``collision_below_m``; with the
    default 0, touching or inside) shaded over its span and marked with a red X at its deepest
    sample, labelled with how long before it the last warning was spoken ("no warning" when
    none was): the question a researcher asks of a collision is whether the VIP was told in
    time.  Warnings (``warnings_s``, the times cues were spoken) are dotted orange ticks.

    NaN or infinite clearances (no obstacle measured) are skipped: a gap in the line, and they
    neither start nor end a collision.  The collision markers carry ``gid`` :data:`COLLISIONS_GID`.
    """
    path = Path(path)
    (t_line, c_line), usable = _samples(time_s, clearance_m, names=("time_s", "clearance_m"))
    t, c = t_line[usable], c_line[usable]
    warnings = np.sort(np.asarray([w for w in warnings_s if np.isfinite(w)], dtype=float))
    runs = collision_runs(c, collision_below_m)

    fig = _new_figure(11.0, 4.8)
    ax = fig.add_subplot()
    ax.plot(t_line, c_line, "-", color="tab:blue", lw=1.0, label="clearance")  # a gap where a sample is skipped
    ax.axhline(0.0, color=OUTSIDE_COLOUR, lw=1.2, label="touching (0 m)")
    if collision_below_m != 0.0:
        ax.axhline(collision_below_m, color=OUTSIDE_COLOUR, lw=0.8, ls="--", label=f"collision below {collision_below_m:.2f} m")
    deepest = np.array([first + int(np.argmin(c[first:last + 1])) for first, last in runs], dtype=np.int64)
    for (first, last), k in zip(runs, deepest):
        ax.axvspan(t[first], t[last], color=OUTSIDE_COLOUR, alpha=0.15, lw=0)
        before = warnings[warnings <= t[first]]
        note = f"warned {t[first] - before[-1]:.1f} s before" if before.size else "no warning"
        ax.annotate(note, (t[k], c[k]), xytext=(4, -12), textcoords="offset points", fontsize=7, color=OUTSIDE_COLOUR)
    ax.plot(t[deepest], c[deepest], "X", color=OUTSIDE_COLOUR, markeredgecolor="black", ms=10, ls="none", zorder=5,
            gid=COLLISIONS_GID, label=f"collision ({len(runs)})")
    if warnings.size:
        ax.vlines(warnings, 0.0, 1.0, transform=ax.get_xaxis_transform(), colors=WARNING_COLOUR, lw=1.0, ls=":",
                  gid=WARNINGS_GID, label=f"warning spoken ({warnings.size})")
    if not t.size:
        _say_empty(ax)
    ax.set_xlabel("time (s)")
    ax.set_ylabel("clearance to the nearest obstacle (m)")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8, loc="upper right")
    summary = f"min {c.min():.2f} m, {len(runs)} collision(s), {warnings.size} warning(s)" if t.size else NO_SAMPLES
    ax.set_title(title or f"VIP clearance to the nearest obstacle: {summary}")
    fig.savefig(path, dpi=dpi)
    return path
