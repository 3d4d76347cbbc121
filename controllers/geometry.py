"""The band of valid (h', d): where the drone may sit behind the VIP so that the
camera sees the VIP and enough of the way ahead.

Why this module exists: the paper (section "Formulation for Local Planning")
states the constraint as eq. 1, ``tan(f/2) = h'/d``, plus a straight line
between (h'', d_max) and (h_max, d_min).  That is exact only for one camera
pitch.  Here the band is *derived* from the pinhole projection of the shared
:class:`~perception.camera.CameraModel`, for any mount pitch, so the MPC
(``controllers.mpc``) can use it as linear constraints and the tests can check
it by projecting 3-D points.

Geometry (the drone faces the VIP along the VIP's heading, flat ground):

* ``d``: horizontal distance of the vehicle behind the VIP, metres.
* ``h'``: height of the vehicle above the VIP's head, metres (``h = h' + h''``).
* A point at horizontal distance ``x`` in front of the camera and ``Δ`` below
  it is seen at the depression angle ``β = atan(Δ/x)``.  On the image's
  centre column its row is ``v = c_y + f_y tan(β - θ)`` (θ = mount pitch
  below the horizon), so it is inside the image (with a margin of ``m``
  pixels) iff ``θ - α_top <= β <= θ + α_bot`` with
  ``tan α_top = (c_y - m)/f_y`` and ``tan α_bot = (H - c_y - m)/f_y``.
* Every requirement "point P is inside the image" is then ``Δ >= x tan(θ-α_top)``
  or ``Δ <= x tan(θ+α_bot)``: with Δ and x affine in (d, h'), each is a
  **half-plane**, and the band is a convex polygon.  That is what makes it
  usable as linear (QP) constraints.

Requirements (rows of the band, names used in reports):

``head_below_top_edge``
    head top (Δ = h', x = d) below the top image edge.
``body_above_bottom_edge``
    the point ``body_fraction`` (2/3) of the VIP's height down from the head
    (Δ = h' + 2/3 h'', x = d) above the bottom edge.
``far_ground_below_top_edge``
    the ground ``d' + d_buffer`` ahead of the front of the VIP's body (eq. 2 plus the body's depth,
    ``VipModel.view_ahead_m``; Δ = h, x = d + view ahead) below the top edge.
``near_ground_above_bottom_edge``
    the ground ``near_ground_ahead_m`` ahead of the VIP (where the next steps
    land) above the bottom edge.
``far_width_in_view`` / ``near_width_in_view``
    the free width ``w`` the VIP needs plus ``view_side_margin_m`` each side,
    centred on the path, inside the horizontal field of view at those two ground points (camera depth
    ``z = x cos θ + Δ sin θ``, half width ``w/2 <= z tan(hfov_eff/2)``).
``d_min_safe`` / ``d_max_safe`` / ``clearance_above_head`` / ``max_height``
    the paper's safety bounds 1 m <= d <= 10 m and ours on height.

Where the paper's statement comes from (see :func:`paper_segment`): along the
ray ``h' = d tan(f/2)`` (eq. 1, f = vertical FoV) the head is seen at the
fixed depression ``f/2``, i.e. always on the same image row; that row is the
top edge only for pitch ``θ = f``, the image centre for ``θ = f/2`` and the
bottom edge for a level camera (``θ = 0``).  Walking down the ray towards the
VIP the 2/3-body point sinks in the image until it leaves it: that crossing is
the paper's (h_max, d_min).  The far end is set by the far-ground row (or
the 10 m bound): the paper's (h'', d_max).  Both ends lie on eq. 1, so
``h_max / d_min = h'' / d_max``; the end nearer the VIP therefore has the
*smaller* offset, and the paper's interval "h' in [h'', h_max]" holds with its
ends swapped.  The segment exists only for pitches where the eq. 1 row is
inside the image (``0 <= θ <= f``, with margins): the paper's statement needs
the pitch to be consistent.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from scipy.optimize import linprog

from perception.camera import CameraModel
from perception.vip_model import PAPER_T_DETECT_S, VipModel

__all__ = [
    "PAPER_T_DETECT_S",
    "Band",
    "BandConfig",
    "CameraModel",
    "PaperSegment",
    "TargetPoint",
    "VipModel",
    "derive_band",
    "paper_segment",
    "plot_band",
]

@dataclass(frozen=True)
class BandConfig:
    """Safety bounds and margins of the band (paper: 1 m <= d_min, d_max <= 10 m)."""

    d_min_safe_m: float = 1.0  # the paper's nearest distance behind the VIP, metres
    d_max_safe_m: float = 10.0  # the paper's furthest: the VIP shrinks in the image and the drone trails; also caps the stop reserve
    min_clearance_above_head_m: float = 0.5  # h' floor, metres: never at head height, whatever the camera would allow
    max_height_m: float = 10.0  # ceiling of h above the ground, metres (the lost climb stops there too): far inside the Geofence's 30 m
    body_fraction: float = 2.0 / 3.0  # the paper's: the point 2/3 of the VIP's height down from the head must be in view
    near_ground_ahead_m: float = 1.0  # the ground this far ahead of the VIP (where the next steps land) must be in view, metres
    margin_px: float = 16.0  # points this near an image edge count as out (16 of 640 px: 2.5 %): the edge cuts a box; more margin, a narrower band
    #: Kept in view beside the width w the VIP needs (``VipModel.required_width_m``), each side:
    #: an obstacle entering the corridor is seen before it is in the way.  0.8 + 2 x 0.6 = 2.0 m.
    view_side_margin_m: float = 0.6

    def __post_init__(self) -> None:
        if not 0.0 < self.d_min_safe_m < self.d_max_safe_m:
            raise ValueError("need 0 < d_min_safe_m < d_max_safe_m")
        if not 0.0 < self.body_fraction <= 1.0:
            raise ValueError("body_fraction must be in (0, 1]")
        if self.margin_px < 0.0:
            raise ValueError("margin_px must be >= 0")
        if not (math.isfinite(self.view_side_margin_m) and self.view_side_margin_m >= 0.0):
            raise ValueError("view_side_margin_m must be >= 0")


@dataclass(frozen=True)
class TargetPoint:
    """The chosen (d, h') and its margin (distance to the nearest band edge, metres)."""

    distance_m: float
    height_above_head_m: float
    margin_m: float
    height_m: float


@dataclass(frozen=True)
class Band:
    """Convex polygon ``A @ [d, h'] <= b`` of valid vehicle positions behind the VIP."""

    a: np.ndarray  # (n, 2): coefficients of d and h'
    b: np.ndarray  # (n,)
    names: tuple[str, ...]
    vip_height_m: float
    lookahead_m: float
    camera: CameraModel = field(repr=False)

    def slack(self, distance_m: float, height_above_head_m: float) -> np.ndarray:
        """b - A x per row, metres-scaled (row-normalised): positive inside."""
        x = np.array([distance_m, height_above_head_m], dtype=float)
        norms = np.linalg.norm(self.a, axis=1)
        return (self.b - self.a @ x) / norms

    def margin_m(self, distance_m: float, height_above_head_m: float) -> float:
        """Signed distance to the nearest edge (negative outside), metres."""
        return float(np.min(self.slack(distance_m, height_above_head_m)))

    def contains(self, distance_m: float, height_above_head_m: float, tol_m: float = 1e-9) -> bool:
        return self.margin_m(distance_m, height_above_head_m) >= -tol_m

    def violated(self, distance_m: float, height_above_head_m: float, tol_m: float = 1e-9) -> list[str]:
        """Names of the requirements a point breaks (for reports)."""
        s = self.slack(distance_m, height_above_head_m)
        return [n for n, v in zip(self.names, s) if v < -tol_m]

    @property
    def is_empty(self) -> bool:
        return self.largest_margin_point() is None

    def largest_margin_point(self) -> TargetPoint | None:
        """The centre of the largest disc inside the band (Chebyshev centre).

        Why: the target must survive tracking errors in every direction; the
        largest-margin point is as far as possible from every edge.  The set
        of such centres is often a segment (the band is long in d); its
        midpoint is returned so the choice is unique.
        """
        norms = np.linalg.norm(self.a, axis=1)
        a_ub = np.hstack([self.a, norms[:, None]])
        res = linprog(c=[0.0, 0.0, -1.0], A_ub=a_ub, b_ub=self.b, bounds=[(None, None), (None, None), (0.0, None)], method="highs")
        if res.status != 0 or res.x is None or res.x[2] <= 1e-9:
            return None
        r_best = float(res.x[2])
        ends = []
        for sign in (1.0, -1.0):
            r2 = linprog(
                c=[sign, 0.0, 0.0], A_ub=a_ub, b_ub=self.b,
                bounds=[(None, None), (None, None), (r_best * 0.999, None)], method="highs",
            )
            ends.append(r2.x[:2] if r2.status == 0 else res.x[:2])
        d, hp = 0.5 * (ends[0] + ends[1])
        return TargetPoint(float(d), float(hp), self.margin_m(d, hp), float(hp + self.vip_height_m))

    def nearest_point(self, distance_m: float, height_above_head_m: float, margin_m: float = 0.0) -> tuple[float, float]:
        """The point of the band (shrunk by margin_m) nearest to a requested (d, h')."""
        norms = np.linalg.norm(self.a, axis=1)
        x0 = np.array([distance_m, height_above_head_m], dtype=float)
        if self.margin_m(*x0) >= margin_m:
            return float(x0[0]), float(x0[1])
        # min |x - x0|_1 as an LP (small and robust); x = x0 + p - q
        a_ub = np.hstack([self.a, -self.a])
        b_ub = self.b - norms * margin_m - self.a @ x0
        res = linprog(c=np.ones(4), A_ub=a_ub, b_ub=b_ub, bounds=[(0.0, None)] * 4, method="highs")
        if res.status != 0:
            raise ValueError("the band is empty with this margin")
        x = x0 + res.x[:2] - res.x[2:]
        return float(x[0]), float(x[1])

    def vertices(self) -> np.ndarray:
        """Polygon vertices (k, 2) in (d, h'), counter-clockwise; empty if the band is empty."""
        pts = []
        n = len(self.b)
        for i in range(n):
            for j in range(i + 1, n):
                m = self.a[[i, j]]
                if abs(np.linalg.det(m)) < 1e-12:
                    continue
                x = np.linalg.solve(m, self.b[[i, j]])
                if np.all(self.a @ x <= self.b + 1e-7):
                    pts.append(x)
        if not pts:
            return np.zeros((0, 2))
        verts = np.unique(np.round(np.array(pts), 9), axis=0)
        c = verts.mean(axis=0)
        order = np.argsort(np.arctan2(verts[:, 1] - c[1], verts[:, 0] - c[0]))
        return verts[order]


def _edge_tangents(camera: CameraModel, margin_px: float) -> tuple[float, float, float]:
    """tan of the top-edge and bottom-edge depression angles, and tan of the effective half hfov."""
    theta = math.radians(camera.pitch_down_deg)
    alpha_top = math.atan((camera.cy - margin_px) / camera.fy)
    alpha_bot = math.atan((camera.height_px - camera.cy - margin_px) / camera.fy)
    half_h = math.atan((camera.cx - margin_px) / camera.fx)
    if theta + alpha_bot >= math.pi / 2 - 1e-6:
        raise ValueError("camera looks past straight down at the bottom edge; the band is not a polygon")
    return math.tan(theta - alpha_top), math.tan(theta + alpha_bot), math.tan(half_h)


def derive_band(
    camera: CameraModel,
    vip: VipModel | None = None,
    config: BandConfig | None = None,
    walking_speed_m_s: float | None = None,
) -> Band:
    """Half-planes of valid (d, h') for this camera and VIP (see the module docstring).

    ``walking_speed_m_s`` overrides the VIP's nominal speed in eq. 2 (the
    follower re-derives the band when the tracked speed changes).
    Camera offset: the optical centre sits ``offset_body_m = (fwd, right, down)``
    from the vehicle reference; with the vehicle facing the VIP, the camera is
    ``fwd`` closer and ``down`` lower, which shifts each half-plane.
    """
    vip = vip or VipModel()
    config = config or BandConfig()
    t_top, t_bot, t_half_h = _edge_tangents(camera, config.margin_px)
    cos_t, sin_t = math.cos(math.radians(camera.pitch_down_deg)), math.sin(math.radians(camera.pitch_down_deg))
    o_fwd, _o_right, o_down = camera.offset_body_m
    hh = vip.height_m
    look = vip.view_ahead_m(walking_speed_m_s)
    near = config.near_ground_ahead_m
    half_w = vip.required_width_m / 2.0 + config.view_side_margin_m

    # In camera terms: x_c = d - o_fwd + ahead, drop = h' - o_down + below_head.
    # "drop >= x_c t" -> t d - h' <= t (o_fwd - ahead) - o_down + below_head
    # "drop <= x_c t" -> -t d + h' <= -t (o_fwd - ahead) + o_down - below_head
    rows: list[tuple[str, float, float, float]] = []

    def below_row(name: str, ahead: float, below_head: float, t: float) -> None:  # point above the row line
        rows.append((name, t, -1.0, t * (o_fwd - ahead) - o_down + below_head))

    def above_row(name: str, ahead: float, below_head: float, t: float) -> None:
        rows.append((name, -t, 1.0, -t * (o_fwd - ahead) + o_down - below_head))

    below_row("head_below_top_edge", 0.0, 0.0, t_top)
    above_row("body_above_bottom_edge", 0.0, config.body_fraction * hh, t_bot)
    below_row("far_ground_below_top_edge", look, hh, t_top)
    above_row("near_ground_above_bottom_edge", near, hh, t_bot)
    # Width: half_w <= t_half_h (cos θ x_c + sin θ drop)  ->  -(c) d - (s) h' <= rhs
    for name, ahead in (("far_width_in_view", look), ("near_width_in_view", near)):
        rhs = t_half_h * (cos_t * (ahead - o_fwd) + sin_t * (hh - o_down)) - half_w
        rows.append((name, -t_half_h * cos_t, -t_half_h * sin_t, rhs))
    rows.append(("d_min_safe", -1.0, 0.0, -config.d_min_safe_m))
    rows.append(("d_max_safe", 1.0, 0.0, config.d_max_safe_m))
    rows.append(("clearance_above_head", 0.0, -1.0, -config.min_clearance_above_head_m))
    rows.append(("max_height", 0.0, 1.0, config.max_height_m - hh))
    a = np.array([[r[1], r[2]] for r in rows])
    b = np.array([r[3] for r in rows])
    return Band(a=a, b=b, names=tuple(r[0] for r in rows), vip_height_m=hh, lookahead_m=look, camera=camera)


@dataclass(frozen=True)
class PaperSegment:
    """The part of eq. 1's ray ``h' = d tan(f/2)`` inside the band (paper's line)."""

    slope: float  # tan(f/2), f = vertical FoV
    d_min_m: float  # paper's d_min (near end)
    d_max_m: float  # paper's d_max (far end)
    h_at_d_min_m: float  # paper's "h_max"
    h_at_d_max_m: float  # paper's "h''" end
    near_limit: str  # requirement that ends the segment near the VIP
    far_limit: str
    head_row_px: float  # image row of the head everywhere on the ray
    pitch_head_at_top_edge_deg: float  # pitch that makes eq. 1 the top-edge line
    pitch_head_centred_deg: float


def paper_segment(band: Band) -> PaperSegment | None:
    """Intersect eq. 1 with the band; None if the ray misses it (pitch inconsistent)."""
    cam = band.camera
    f_rad = math.radians(cam.vertical_fov_deg)
    slope = math.tan(f_rad / 2.0)
    # along x(d) = (d, slope d): rows give  (a0 + a1 slope) d <= b
    k = band.a[:, 0] + band.a[:, 1] * slope
    lo, hi, lo_name, hi_name = 0.0, math.inf, "origin", "none"
    for ki, bi, name in zip(k, band.b, band.names):
        if abs(ki) < 1e-12:
            if bi < 0:
                return None
            continue
        bound = bi / ki
        if ki > 0 and bound < hi:
            hi, hi_name = bound, name
        elif ki < 0 and bound > lo:
            lo, lo_name = bound, name
    if not lo < hi:
        return None
    theta = math.radians(cam.pitch_down_deg)
    row = cam.cy + cam.fy * math.tan(f_rad / 2.0 - theta)
    return PaperSegment(
        slope=slope, d_min_m=lo, d_max_m=hi, h_at_d_min_m=slope * lo, h_at_d_max_m=slope * hi,
        near_limit=lo_name, far_limit=hi_name, head_row_px=row,
        pitch_head_at_top_edge_deg=cam.vertical_fov_deg, pitch_head_centred_deg=cam.vertical_fov_deg / 2.0,
    )


def plot_band(band: Band, path: str, target: TargetPoint | None = None, title: str | None = None) -> None:
    """Save a PNG of the band in the (d, h') plane, its edges, eq. 1 and the target."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(10.5, 5.5))
    d = np.linspace(0.0, 12.0, 200)
    for (a0, a1), bi, name in zip(band.a, band.b, band.names):
        if abs(a1) > 1e-9:
            ax.plot(d, (bi - a0 * d) / a1, lw=0.8, ls="--", label=name)
        else:
            ax.axvline(bi / a0, lw=0.8, ls=":", label=name)
    verts = band.vertices()
    if len(verts):
        ax.fill(verts[:, 0], verts[:, 1], alpha=0.25, color="tab:green", label="valid band")
    seg = paper_segment(band)
    ax.plot(d, d * math.tan(math.radians(band.camera.vertical_fov_deg) / 2.0), color="k", lw=1.2, label="eq. 1: h' = d tan(f/2)")
    if seg is not None:
        ax.plot([seg.d_min_m, seg.d_max_m], [seg.h_at_d_min_m, seg.h_at_d_max_m], color="tab:red", lw=3,
                label=f"paper's segment d in [{seg.d_min_m:.2f}, {seg.d_max_m:.2f}] m")
    if target is not None:
        ax.plot(target.distance_m, target.height_above_head_m, "r*", ms=14,
                label=f"target d={target.distance_m:.2f} m, h'={target.height_above_head_m:.2f} m")
    ax.set_xlim(0, 12)
    ax.set_ylim(-1, 10)
    ax.set_xlabel("d: horizontal distance behind the VIP (m)")
    ax.set_ylabel("h': height above the VIP's head (m)")
    cam = band.camera
    ax.set_title(title or f"Valid (d, h') band: pitch {cam.pitch_down_deg:.0f} deg, vFoV {cam.vertical_fov_deg:.1f} deg, "
                 f"VIP {band.vip_height_m:.2f} m, look-ahead {band.lookahead_m:.2f} m", fontsize=9)
    ax.legend(fontsize=7, loc="upper left", bbox_to_anchor=(1.01, 1.0))
    ax.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
