"""Circle-marker detection: blobs and edges (paper §5.1), sub-pixel centres, identification.

Pipeline for one grey image:

1. *Blob detection* as in the paper's V-Rep filter chain (invert, edge + blob): Otsu threshold,
   then ``findContours(RETR_CCOMP)``; the marker's circles are the dark *holes* inside a bright
   component (the white plate), so dark things outside the plate never become candidates.
   Each hole keeps the id of that component: with several markers in view (each steel plate
   carries two), the circles are grouped by paper and every group is judged on its own
   (`detect_marker`), so the circles of two markers are never mixed.
2. *Edge* check: an ellipse is fitted to each hole's edge (``fitEllipseDirect`` on the contour,
   4x faster than ``fitEllipse`` with the same use here). The
   contour's radial deviation from that ellipse flags occluded or merged circles.
3. *Identification* against the layout (`identify`): the four outer corners of the grid are the
   maximum-area quadrilateral on the convex hull, the anchor is the corner whose blob is much
   larger than its neighbours, the rotational sense fixes the rest (the camera sees the printed
   face, never its mirror image); a homography from the corners predicts every circle, and
   each must be matched uniquely.
4. *Sub-pixel centre*: grey-weighted centroid, weights ``clip((b − I)/(b − k), 0, 1)`` with the
   local white level b (ring just outside the edge) and black level k (core), inside the edge
   ellipse grown by a few pixels. Measured on supersampled synthetic renders (tests,
   ``test_vision_detect.py``, 8x supersampled, 0.25–0.5 m, 0–45° tilt), against the exact
   projected ellipse centre: grey centroid 0.002–0.007 px rms, the edge ellipse fit on the pixel
   contour 0.06–0.11 px (it is quantised to the pixel grid). So the centroid is the measurement
   and the edge ellipse is only its window and the shape check; notes/peers-and-accuracy.md
   §4b A found the same ranking (0.01 vs 0.1 px class).

What is measured is the centre of the *imaged ellipse*, not the image of the circle centre; the
difference (perspective eccentricity) is corrected in `vision.pose`.

Views that must not become a pose raise `RefusedView` with a reason: ``no_marker``, ``partial``
(circles missing with the marker at the image border, or circles too near the border to measure),
``occluded`` (missing or misshapen circles inside the frame), ``too_small``, ``blurred``,
``too_oblique``, ``not_identified``.
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass, field
from functools import lru_cache

import cv2
import numpy as np

from vision.camera import CameraModel
from vision.exceptions import InputError, RefusedView
from vision.marker import DEFAULT_LAYOUT, MarkerLayout


@dataclass(frozen=True)
class DetectorConfig:
    """Acceptance limits of the detector (pixels unless stated).

    Attributes:
        min_semi_minor_px: smallest accepted ellipse semi-minor axis; below it the centroid
            loses its sub-pixel accuracy and the view is ``too_small``.
        border_margin_px: circles whose grown ROI comes closer than this to the image border
            are treated as cut off (``partial``).
        max_edge_deviation_px: max radial deviation of a circle's pixel contour from its fitted
            ellipse. Intact circles show 0.5–0.85 px (the contour runs on pixel centres;
            measured 0.25–0.55 m, 0–60° tilt, noise 0–3); a circle with a bite taken out of
            it shows > 1.5 px. Beyond the limit the circle is misshapen (``occluded``).
        max_blur_sigma_px: median edge spread (Gaussian-sigma equivalent) beyond which the view
            is ``blurred``.
        min_axis_ratio: smallest accepted minor/major axis ratio of the imaged circles, a
            cheap tilt limit before any pose exists (0.34 ≈ cos 70°).
        max_homography_rms_px: rms residual of the identified centres to the best homography;
            ellipse centres deviate from a homography by the perspective eccentricity (< 1 px
            for this marker in range), more means a wrong identification.
        roi_grow_px: how far the centroid window extends past the fitted edge.
        anchor_ratio: the anchor blob must be this much larger than its two nearest blobs.
        min_surround_fraction: with more blobs than circles, blobs whose surroundings are darker
            than this fraction of the median surroundings are not the marker's.
        min_gap_px: smallest edge-to-edge gap between neighbouring circles (conservative,
            along semi-major axes); below it the centroid windows cannot be kept apart.
    """

    min_semi_minor_px: float = 2.5
    border_margin_px: float = 1.0
    max_edge_deviation_px: float = 1.2
    max_blur_sigma_px: float = 1.5
    min_axis_ratio: float = 0.34
    max_homography_rms_px: float = 1.5
    roi_grow_px: float = 2.5
    anchor_ratio: float = 1.5
    min_gap_px: float = 3.0
    min_surround_fraction: float = 0.85


@dataclass(frozen=True)
class DetectionQuality:
    """Figures of merit of one detection (pixels unless stated).

    Attributes:
        circles_found / circles_expected: identified circles vs layout.
        marker_area_fraction: area of the grid's outer quadrilateral / image area.
        min_semi_minor_px: smallest imaged semi-minor axis.
        min_axis_ratio: smallest minor/major ratio (1 = square-on).
        blur_sigma_px: median edge spread of the circles (≈0.4 for a sharp anti-aliased edge).
        max_edge_deviation_px: largest contour-to-ellipse deviation.
        homography_rms_px: rms of centres to the best-fit homography (eccentricity + noise).
        centroid_edge_rms_px: rms difference between centroid and edge-ellipse centres.
        other_markers: other markers (whole or partly seen) in the image besides the measured
            one: other bright regions holding at least 4 circle-like blobs.
    """

    circles_found: int
    circles_expected: int
    marker_area_fraction: float
    min_semi_minor_px: float
    min_axis_ratio: float
    blur_sigma_px: float
    max_edge_deviation_px: float
    homography_rms_px: float
    centroid_edge_rms_px: float
    other_markers: int = 0

    def as_dict(self) -> dict[str, float | int]:
        return {k: getattr(self, k) for k in self.__dataclass_fields__}


@dataclass(frozen=True)
class Detection:
    """Identified circles of one image, ordered by layout id.

    Attributes:
        centres_px: (N, 2) grey-centroid centres in image pixels (as imaged, distorted).
        centres_ideal_px: (N, 2) the same, distortion removed (ideal pinhole pixels): the input
            of pose estimation.
        edge_centres_px: (N, 2) centres of the ellipses fitted to the edges (for comparison).
        ellipses: (N, 5) edge ellipses: centre u, v, semi-major, semi-minor (px), angle (rad).
        quality: figures of merit.
        image_size: (width, height).
    """

    centres_px: np.ndarray
    centres_ideal_px: np.ndarray
    edge_centres_px: np.ndarray
    ellipses: np.ndarray
    quality: DetectionQuality
    image_size: tuple[int, int]
    layout: MarkerLayout = field(default=DEFAULT_LAYOUT, repr=False)


@dataclass(frozen=True)
class _Candidates:
    """Dark holes inside bright components, as arrays (one row per blob)."""

    ell: np.ndarray  # (M, 5) edge ellipses: u, v, semi-major, semi-minor (px), angle (rad)
    area: np.ndarray  # (M,) contour area px²
    deviation: np.ndarray  # (M,) max radial deviation of the contour from its ellipse, px
    bbox: np.ndarray  # (M, 4) int: x0, y0, x1, y1 (inclusive) of the contour
    region: np.ndarray  # (M,) id of the bright component (the white plate) around the hole

    def __len__(self) -> int:
        return len(self.area)

    def take(self, sel: np.ndarray) -> _Candidates:
        return _Candidates(self.ell[sel], self.area[sel], self.deviation[sel], self.bbox[sel], self.region[sel])

    def near_border(self, w: int, h: int, margin: float) -> np.ndarray:
        """(M,) blobs whose bounding box comes closer than ``margin`` px to the image border."""
        b = self.bbox
        return (b[:, 0] < margin) | (b[:, 1] < margin) | (b[:, 2] + 1 > w - margin) | (b[:, 3] + 1 > h - margin)


_NO_CANDIDATES = _Candidates(np.zeros((0, 5)), np.zeros(0), np.zeros(0), np.zeros((0, 4), int), np.zeros(0, int))


def to_grey(image: np.ndarray) -> np.ndarray:
    """uint8 (H, W) or (H, W, 3) RGB → uint8 (H, W) grey."""
    img = np.asarray(image)
    if img.dtype != np.uint8:
        raise InputError(f"image must be uint8, got {img.dtype}")
    if img.ndim == 2:
        return img
    if img.ndim == 3 and img.shape[2] == 3:
        return cv2.cvtColor(img, cv2.COLOR_RGB2GRAY)
    raise InputError(f"image must be (H, W) or (H, W, 3), got {img.shape}")


def _ellipse_deviations(pts: np.ndarray, counts: np.ndarray, ell: np.ndarray) -> np.ndarray:
    """Max radial distance (px) of each contour's points to its fitted ellipse.

    ``pts`` (P, 2) are the contour points, contour after contour, ``counts`` (E,) how many
    points each contour has, ``ell`` (E, 5) the ellipses (u, v, a, b, angle). The radial distance
    is the normalised radius error scaled by the local radius (exact on a circle). The contour
    runs along the centres of the boundary pixels, so a perfect circle already shows ~0.5–0.85 px.
    """
    e = np.repeat(
        np.column_stack([ell[:, :2], np.cos(ell[:, 4]), np.sin(ell[:, 4]), 1.0 / ell[:, 2], 1.0 / ell[:, 3]]).T,
        counts,
        axis=1,
    )  # (6, P): u, v, cos, sin, 1/a, 1/b per point
    du, dv = pts[:, 0] - e[0], pts[:, 1] - e[1]
    x = du * e[2] + dv * e[3]
    y = dv * e[2] - du * e[3]
    r = np.hypot(x, y)
    rho = np.hypot(x * e[4], y * e[5])
    dev = np.abs(rho - 1.0) * r / np.maximum(rho, 1e-9)
    return np.maximum.reduceat(dev, np.concatenate([[0], np.cumsum(counts)[:-1]]))


def _candidates(grey: np.ndarray) -> _Candidates:
    # Otsu's level from every other row and column (a quarter of the pixels, the same two
    # modes), then the full-resolution threshold at that level: 3x cheaper than Otsu on all.
    level, _ = cv2.threshold(grey[::2, ::2].copy(), 0, 255, cv2.THRESH_BINARY + cv2.THRESH_OTSU)
    _, binary = cv2.threshold(grey, level, 255, cv2.THRESH_BINARY)
    contours, hierarchy = cv2.findContours(binary, cv2.RETR_CCOMP, cv2.CHAIN_APPROX_NONE)
    if hierarchy is None:
        return _NO_CANDIDATES
    parent = hierarchy[0][:, 3]
    # Holes (a parent: the bright component they sit in) long enough to measure.
    lens = np.fromiter(map(len, contours), dtype=np.intp, count=len(contours))
    idx = np.flatnonzero((parent >= 0) & (lens >= 12))
    if idx.size == 0:
        return _NO_CANDIDATES
    pts = np.concatenate([contours[i] for i in idx]).reshape(-1, 2)
    n_pts = lens[idx]
    start = np.concatenate([[0], np.cumsum(n_pts)[:-1]])
    # Shoelace areas and bounding boxes of all contours at once.
    nxt = np.arange(1, len(pts) + 1)
    nxt[start + n_pts - 1] = start
    x, y = pts[:, 0].astype(float), pts[:, 1].astype(float)
    area = 0.5 * np.abs(np.add.reduceat(x * y[nxt] - x[nxt] * y, start))
    bbox = np.column_stack(
        [
            np.minimum.reduceat(pts[:, 0], start),
            np.minimum.reduceat(pts[:, 1], start),
            np.maximum.reduceat(pts[:, 0], start),
            np.maximum.reduceat(pts[:, 1], start),
        ]
    )
    # OpenCV returns (centre, full axes, angle of the first axis in degrees).
    big = area >= 12.0
    fits = np.full((idx.size, 5), np.nan)
    if big.any():
        fits[big] = [
            (u, v, d1, d2, ang) for (u, v), (d1, d2), ang in map(cv2.fitEllipseDirect, (contours[i] for i in idx[big]))
        ]
    swap = fits[:, 3] > fits[:, 2]  # make axis 2 the semi-major one
    ells = np.column_stack(
        [
            fits[:, :2],
            0.5 * np.maximum(fits[:, 2], fits[:, 3]),
            0.5 * np.minimum(fits[:, 2], fits[:, 3]),
            np.radians(fits[:, 4] + np.where(swap, 90.0, 0.0)),
        ]
    )
    keep = np.isfinite(ells).all(axis=1) & (ells[:, 3] > 0)
    if not keep.any():
        return _NO_CANDIDATES
    if not keep.all():
        pts = pts[np.repeat(keep, n_pts)]
    dev = _ellipse_deviations(pts, n_pts[keep], ells[keep])
    return _Candidates(ells[keep], area[keep], dev, bbox[keep], parent[idx[keep]].astype(np.intp))


def _median(x: np.ndarray) -> float:
    """``np.median`` of a short 1-D array, without its overhead (it is called a few times a frame)."""
    v = np.sort(x)
    k = len(v) // 2
    return float(v[k] if len(v) % 2 else 0.5 * (v[k - 1] + v[k]))


@lru_cache(maxsize=64)
def _quads(n: int) -> np.ndarray:
    return np.array(list(itertools.combinations(range(n), 4)))


def identify(
    centres: np.ndarray,
    sizes: np.ndarray,
    layout: MarkerLayout = DEFAULT_LAYOUT,
    *,
    anchor_ratio: float = 1.5,
    max_homography_rms_px: float = 1.5,
) -> tuple[np.ndarray, float, float]:
    """Match ``layout.count`` image blobs to the layout ids.

    Args:
        centres: (N, 2) blob centres in pixels, N = layout.count.
        sizes: (N,) blob sizes (area or diameter; only ratios are used).
        layout: the marker layout.
        anchor_ratio: how much larger (in ``sizes``) the anchor must be than its neighbours.
        max_homography_rms_px: acceptance limit of the final homography fit.

    Returns:
        (order, homography_rms_px, quad_area_px2): ``order[id]`` is the index into ``centres``
        of circle ``id``.

    Raises:
        RefusedView("not_identified") when the corners, the anchor or a unique match fail.
    """
    pts = np.asarray(centres, dtype=float)
    n = layout.count
    if pts.shape != (n, 2):
        raise InputError(f"identify: centres must be ({n}, 2), got {pts.shape}")
    size = np.asarray(sizes, dtype=float).reshape(-1)
    hull = cv2.convexHull(pts.astype(np.float32), returnPoints=False).reshape(-1)
    if hull.size < 4:
        raise RefusedView("not_identified", "the circle centres are collinear")
    # The grid's outer corners = the largest-area quadrilateral with vertices on the hull
    # (hull order kept, so every combination is a simple polygon).
    combos = _quads(int(hull.size))
    q = pts[hull[combos]]  # (M, 4, 2)
    # Signed area of a simple quadrilateral: half the cross product of its diagonals.
    d02, d13 = q[:, 2] - q[:, 0], q[:, 3] - q[:, 1]
    area = 0.5 * (d02[:, 0] * d13[:, 1] - d02[:, 1] * d13[:, 0])
    best = int(np.argmax(np.abs(area)))
    corners = hull[combos[best]]
    if area[best] < 0:  # make the order positive (clockwise on screen, y down) like the layout
        corners = corners[::-1]
    # Anchor: the corner blob much larger than its two nearest neighbours (a local ratio, so
    # perspective size changes across the plate cancel).
    diff = pts[corners, None, :] - pts[None, :, :]
    nn = np.argsort(np.einsum("kij,kij->ki", diff, diff), axis=1)[:, 1:3]  # (4, 2), [0] is itself
    ratios = size[corners] / np.maximum(size[nn].mean(axis=1), 1e-12)
    order_r = np.argsort(ratios)[::-1]
    if ratios[order_r[0]] < anchor_ratio or ratios[order_r[1]] > 0.5 * (1 + anchor_ratio):
        raise RefusedView(
            "not_identified",
            f"no unique anchor circle (corner size ratios {np.round(ratios, 2).tolist()}, need one >= {anchor_ratio})",
        )
    corners = np.roll(corners, -int(order_r[0]))
    src = layout.centres[list(layout.corner_ids)].astype(np.float32)
    H = cv2.getPerspectiveTransform(src, pts[corners].astype(np.float32))
    pred = cv2.perspectiveTransform(layout.centres.reshape(-1, 1, 2), H).reshape(-1, 2)
    diff = pred[:, None, :] - pts[None, :, :]
    d = np.sqrt(np.einsum("ijk,ijk->ij", diff, diff))  # (id, blob)
    order = np.argmin(d, axis=1)
    # Match radius: a third of the local pitch in pixels, from the predicted neighbours.
    diff = pred[:, None, :] - pred[None, :, :]
    pp = np.einsum("ijk,ijk->ij", diff, diff)
    np.fill_diagonal(pp, np.inf)
    pitch_px = np.sqrt(pp.min(axis=1))
    if len(set(order.tolist())) != n or np.any(d[np.arange(n), order] > pitch_px / 3):
        raise RefusedView("not_identified", "the blobs do not match the marker layout")
    matched = pts[order]
    Hf, _ = cv2.findHomography(layout.centres, matched, 0)
    if Hf is None:
        raise RefusedView("not_identified", "homography fit failed")
    res = cv2.perspectiveTransform(layout.centres.reshape(-1, 1, 2), Hf).reshape(-1, 2) - matched
    rms = float(np.sqrt(np.mean(np.sum(res**2, axis=1))))
    if rms > max_homography_rms_px:
        raise RefusedView(
            "not_identified",
            f"centres fit the layout homography with rms {rms:.2f} px > {max_homography_rms_px}",
        )
    return order, rms, float(abs(area[best]))


def _surround_level(grey: np.ndarray, ell: np.ndarray, offset: float = 3.0) -> np.ndarray:
    """(N,) median grey level on a loop ``offset`` px outside each ellipse (its background)."""
    phi = np.linspace(0.0, 2 * np.pi, 32, endpoint=False)
    u0, v0, a, b, th = (c[:, None] for c in ell.T)
    x, y = (a + offset) * np.cos(phi), (b + offset) * np.sin(phi)
    u = np.rint(u0 + x * np.cos(th) - y * np.sin(th)).astype(int)
    v = np.rint(v0 + x * np.sin(th) + y * np.cos(th)).astype(int)
    h, w = grey.shape
    ring = np.sort(grey[np.clip(v, 0, h - 1), np.clip(u, 0, w - 1)], axis=1)
    return 0.5 * (ring[:, 15].astype(float) + ring[:, 16])  # median of the 32 samples


def _grey_centroids(grey: np.ndarray, ell: np.ndarray, grow: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Grey-weighted centroids of all circles at once.

    Args:
        grey: the image.
        ell: (N, 5) edge ellipses (u, v, a, b, angle).
        grow: how far (px) the weight window extends past the edge.

    Returns:
        centres (N, 2) px, edge spread (N,) as a Gaussian sigma in px, gap (N,) px to the
        nearest neighbour's edge (small gaps shrink the windows; the caller judges them).
    """
    u0, v0, a, b, th = ell.T
    # Conservative edge-to-edge gap to the nearest neighbour (semi-major axes), so a window
    # never reaches into the next circle at steep tilts.
    diff = ell[:, None, :2] - ell[None, :, :2]
    gapm = np.sqrt(np.einsum("ijk,ijk->ij", diff, diff)) - a[:, None] - a[None, :]
    np.fill_diagonal(gapm, np.inf)
    gap = gapm.min(axis=1)
    g = np.minimum(np.maximum(np.minimum(grow, gap / 2 - 0.5), 0.5), grow)  # np.clip, without its overhead
    ring_hi = np.maximum(np.minimum(g + 2.5, gap - 1.0), g + 0.5)
    need = np.ceil(a + ring_hi).astype(int) + 1
    # One batch, all windows of the largest size: the fixed cost of a batch (~60 array
    # operations) outweighs the extra pixels of the anchor-sized windows.
    centres, spread, ok = _centroid_batch(grey, ell, g, ring_hi, int(need.max()))
    spread = np.where(ok, spread, np.inf)
    return centres, spread, np.where(ok, gap, -np.inf)


def _centroid_batch(
    grey: np.ndarray, ell: np.ndarray, g: np.ndarray, ring_hi: np.ndarray, R: int
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    # All circles of the batch in one (N, S, S) stack of square windows, S = 2R + 1, centred on
    # the rounded ellipse centres. Costs scale with the number of full-stack operations, so the
    # geometry is a quadratic form and the masks are thresholds on it (no per-pixel rotation,
    # no square root), and reductions go through separable sums and matmuls.
    f32 = np.float32
    n = len(ell)
    S = 2 * R + 1
    off = np.arange(-R, R + 1)
    ui = np.rint(ell[:, 0]).astype(np.intp)
    vi = np.rint(ell[:, 1]).astype(np.intp)
    h, w = grey.shape
    clipped = ui.min() - R < 0 or vi.min() - R < 0 or ui.max() + R >= w or vi.max() + R >= h
    if clipped:
        cols = ui[:, None, None] + off[None, None, :]  # (N, 1, S) pixel columns
        rows = vi[:, None, None] + off[None, :, None]  # (N, S, 1) pixel rows
        roi = grey[np.clip(rows, 0, h - 1), np.clip(cols, 0, w - 1)].astype(f32)
    else:
        windows = np.lib.stride_tricks.as_strided(grey, (h - S + 1, w - S + 1, S, S), grey.strides * 2, writeable=False)
        roi = windows[vi - R, ui - R].astype(f32)
    offf = off.astype(f32)
    dxv = offf[None, :] - (ell[:, 0] - ui).astype(f32)[:, None]  # (N, S) along columns
    dyv = offf[None, :] - (ell[:, 1] - vi).astype(f32)[:, None]  # (N, S) along rows
    dy = dyv[:, :, None]
    a, b, th = ell[:, 2], ell[:, 3], ell[:, 4]
    cs, sn = np.cos(th), np.sin(th)
    # rho² = x²/a² + y²/b² in the ellipse's axes (x = dx c + dy s, y = dy c − dx s), expanded.
    qa = (cs * cs / (a * a) + sn * sn / (b * b)).astype(f32)[:, None]
    qb = (sn * sn / (a * a) + cs * cs / (b * b)).astype(f32)[:, None]
    qc = (2.0 * cs * sn * (1.0 / (a * a) - 1.0 / (b * b))).astype(f32)[:, None]
    q = (qc * dxv)[:, None, :] * dy
    q += (qa * dxv * dxv)[:, None, :]
    q += (qb * dyv * dyv)[:, :, None]
    # Approximate signed distance to the edge ellipse in px: (rho − 1) times the mean semi-axis
    # (exact on a circle). Its level sets are ellipses concentric with the edge ellipse, so the
    # windows stay point-symmetric about it and add no centroid bias. Thresholds on the distance
    # are thresholds on rho²: dist < d  ⇔  rho² < (1 + d/m)².
    m = 0.5 * (a + b)
    t_win = ((1.0 + g / m) ** 2).astype(f32)[:, None, None]
    t_ring = ((1.0 + ring_hi / m) ** 2).astype(f32)[:, None, None]
    t_core = ((1.0 - np.minimum(2.0, 0.5 * b) / m) ** 2).astype(f32)[:, None, None]
    win = q < t_win
    ring = q < t_ring
    ring ^= win  # g <= dist < ring_hi (win is inside ring)
    core = q < t_core
    if clipped:  # window pixels outside the image take no part
        inside = (cols >= 0) & (cols < w) & (rows >= 0) & (rows < h)
        ring &= inside
        win &= inside
    # Shading: light falls off across the plate, and a brightness slope under a circle pulls a
    # grey centroid towards the darker side (0.02 px for a 30 % fall-off across the image,
    # measured). Light multiplies the printed albedo, so fit a plane L = c0 + c1 dx + c2 dy to the
    # white ring and divide it out: white → 1, black → its albedo ratio k, whatever the slope.
    # Least-squares plane through the ring pixels from separable moments: dx varies along
    # columns only and dy along rows only, so Σ dyⁱ dxʲ over the ring is two small matmuls.
    rw = ring.astype(f32)
    bx = np.empty((n, S, 3), f32)  # 1, dx, dx² along columns
    bx[:, :, 0], bx[:, :, 1], bx[:, :, 2] = 1.0, dxv, dxv * dxv
    byt = np.empty((n, 3, S), f32)  # 1, dy, dy² along rows
    byt[:, 0], byt[:, 1], byt[:, 2] = 1.0, dyv, dyv * dyv
    m_ring = (byt @ (rw @ bx)).astype(np.float64)  # (N, 3, 3): [i, j] = Σ dyⁱ dxʲ
    rw *= roi
    m_grey = (byt[:, :2] @ (rw @ bx[:, :, :2])).astype(np.float64)  # Σ I dyⁱ dxʲ, i, j < 2
    # Normal equations [[n, Σdx, Σdy], [Σdx, Σdx², Σdxdy], [Σdy, Σdxdy, Σdy²]] c = [ΣI, ΣIdx, ΣIdy],
    # solved by the adjugate (symmetric 3 x 3, all circles at once).
    s0, sx, sy = m_ring[:, 0, 0], m_ring[:, 0, 1], m_ring[:, 1, 0]
    sxx, syy, sxy = m_ring[:, 0, 2], m_ring[:, 2, 0], m_ring[:, 1, 1]
    r0, r1, r2 = m_grey[:, 0, 0], m_grey[:, 0, 1], m_grey[:, 1, 0]
    c00, c01, c02 = sxx * syy - sxy * sxy, sxy * sy - sx * syy, sx * sxy - sxx * sy
    c11, c12, c22 = s0 * syy - sy * sy, sx * sy - s0 * sxy, s0 * sxx - sx * sx
    det = s0 * c00 + sx * c01 + sy * c02
    fit_ok = (s0 >= 8) & (np.abs(det) > 1e-9 * np.maximum(s0 * sxx * syy, 1.0))
    det = np.where(fit_ok, det, 1.0)  # keeps the solve defined; those circles are refused below
    coef = (
        np.column_stack(
            [c00 * r0 + c01 * r1 + c02 * r2, c01 * r0 + c11 * r1 + c12 * r2, c02 * r0 + c12 * r1 + c22 * r2]
        )
        / det[:, None]
    ).astype(f32)
    light = (coef[:, 0, None] + coef[:, 1, None] * dxv)[:, None, :] + (coef[:, 2, None] * dyv)[:, :, None]
    white = coef[:, 0]
    # Guard against a degenerate plane going dark inside the window (only then is it clamped).
    if np.any(coef[:, 0] - (R + 1) * (np.abs(coef[:, 1]) + np.abs(coef[:, 2])) < 1.0):  # |dx|, |dy| <= R + 1/2
        np.maximum(light, f32(1.0), out=light)
    norm = np.divide(roi, light, out=roi)
    flat = (n, S * S)
    core_f = core.reshape(n, 1, S * S).astype(f32)
    core_n = core_f.sum(axis=2)[:, 0]
    k = (core_f @ norm.reshape(n, S * S, 1))[:, 0, 0] / np.maximum(core_n, 1)
    black = k * white
    # Weights clip((1 − norm)/(1 − k), 0, 1) inside the window, 0 outside.
    wgt = np.subtract(f32(1.0), norm, out=norm)
    wgt *= (1.0 / np.maximum(1.0 - k, f32(1e-3))).astype(f32)[:, None, None]
    np.clip(wgt, f32(0.0), f32(1.0), out=wgt)
    wgt *= win
    # Centroid in float64 about the integer window centre (keeps float32 rounding out).
    b2 = np.column_stack([np.ones(S), off])  # (S, 2): 1, offset
    # (N, 2, 2): [i, j] = Σ w dvⁱ duʲ; per-row sums (≤ S terms) in float32, the rest in float64.
    mom = b2.T @ (wgt @ b2.astype(f32)).astype(np.float64)
    m00 = mom[:, 0, 0]
    cu = mom[:, 0, 1] / m00 + ui
    cv = mom[:, 1, 0] / m00 + vi
    # Edge spread: the band where the weight is between 1/4 and 3/4 is 1.349 sigma wide for a
    # Gaussian-blurred step; its area over the perimeter (Ramanujan) is that width.
    hh = ((a - b) / (a + b)) ** 2
    perim = np.pi * (a + b) * (1 + 3 * hh / (10 + np.sqrt(4 - 3 * hh)))
    wgt -= f32(0.5)
    band = (np.abs(wgt, out=wgt) < f32(0.25)).reshape(flat).sum(axis=1)
    ok = (white - black >= 10.0) & (m00 > 0) & fit_ok
    return np.column_stack([cu, cv]), band / perim / 1.349, ok


def _border_margin(cfg: DetectorConfig) -> float:
    """How close (px) a circle's bounding box may come to the image border: its centroid window
    (grown by ``roi_grow_px``) and the surround ring just outside it must stay in the image."""
    return cfg.border_margin_px + cfg.roi_grow_px + 3.0


def _marker_sized(grey: np.ndarray, n: int, cfg: DetectorConfig) -> _Candidates:
    """The dark holes that may be circles of a marker of ``n`` circles: of marker size (the
    ordinary circles dominate the median area) and, when there are more than ``n`` or some touch
    the border, with surroundings as bright as the majority's."""
    h, w = grey.shape
    cands = _candidates(grey)
    if not len(cands):
        return cands
    med = _median(cands.area)
    sized = cands.take((cands.area >= 0.2 * med) & (cands.area <= 5.0 * med))
    if len(sized) > n or sized.near_border(w, h, _border_margin(cfg)).any():
        # Dark blobs that are not the marker's (drilled holes, screws on the grey workpiece
        # around the paper) sit on a darker background than the printed circles: keep the
        # blobs whose surroundings are as bright as the majority's (the marker's white).
        level = _surround_level(grey, sized.ell)
        sized = sized.take(level >= cfg.min_surround_fraction * _median(level))
    return sized


def circle_groups(
    image: np.ndarray, layout: MarkerLayout = DEFAULT_LAYOUT, config: DetectorConfig | None = None
) -> list[np.ndarray]:
    """Where markers are seen, whole or not: the circle-like blobs `detect_marker` would judge,
    grouped by the bright area (the marker's paper) they sit in, before any judgement.

    For guiding the camera when a view is refused: a marker cut by the frame or seen too
    small still shows where it is. Only groups of at least 4 blobs (a quadrilateral) count.

    Args:
        image: uint8 (H, W) grey or (H, W, 3) RGB.
        layout: the marker layout (its circle count sets the blob filter).
        config: detector limits (the border margin of the blob filter).

    Returns:
        One (N_k, 2) array of blob centres (edge-ellipse centres, image pixels as imaged) per
        group, the fullest group first; empty when no marker is seen at all.
    """
    grey = to_grey(image)
    sized = _marker_sized(grey, layout.count, config or DetectorConfig())
    groups = [sized.ell[sized.region == r, :2] for r in np.unique(sized.region)]
    return sorted((g for g in groups if len(g) >= 4), key=len, reverse=True)


def detect_marker(
    image: np.ndarray,
    camera: CameraModel,
    layout: MarkerLayout = DEFAULT_LAYOUT,
    config: DetectorConfig | None = None,
    *,
    expected_px: tuple[float, float] | None = None,
) -> Detection:
    """Find, identify and measure every circle of the marker in one image.

    Several markers may be in view (each plate carries two): the circles are grouped by the
    bright component (the white paper) they sit in, and each group is judged on its own, so
    circles of two markers are never mixed. A group is *complete* when all its circles are
    found, well shaped and clear of the image border. With one complete group that one is
    measured; with several, the one whose circles' mean is nearest ``expected_px``; the number
    of other markers seen is ``quality.other_markers``. Without a complete group the group with
    the most circles is judged as a single marker would be (``partial``, ``occluded``, ...).

    Args:
        image: uint8 (H, W) grey or (H, W, 3) RGB, as produced by ``camera``.
        camera: the camera (its distortion is removed from the measured centres).
        layout: the marker layout.
        config: acceptance limits.
        expected_px: (u, v) pixel where the wanted marker is expected, to choose among several
            complete markers; default the image centre.

    Returns:
        The detection, circles ordered by layout id.

    Raises:
        RefusedView: the view is partial, occluded, too small, blurred, too oblique or not
            identifiable; ``.reason`` says which.
    """
    cfg = config or DetectorConfig()
    grey = to_grey(image)
    h, w = grey.shape
    if (w, h) != (camera.width, camera.height):
        raise InputError(f"image is {w} x {h}, camera is {camera.width} x {camera.height}")
    if expected_px is not None and (np.shape(expected_px) != (2,) or not np.all(np.isfinite(expected_px))):
        raise InputError(f"expected_px must be two finite pixel coordinates (u, v), got {expected_px!r}")
    n = layout.count
    sized = _marker_sized(grey, n, cfg)
    if not len(sized):
        raise RefusedView("no_marker", "no dark circles inside a bright area")
    margin = _border_margin(cfg)
    regions, counts = np.unique(sized.region, return_counts=True)
    if len(regions) <= 1:
        return _measure_group(grey, camera, layout, cfg, sized, 0)
    groups = [sized.take(sized.region == r) for r in regions]
    hint = np.asarray(expected_px if expected_px is not None else ((w - 1) / 2, (h - 1) / 2), dtype=float)
    dist = np.array([np.linalg.norm(g.ell[:, :2].mean(axis=0) - hint) for g in groups])
    complete = []
    for k, g in enumerate(groups):
        good = g.deviation <= cfg.max_edge_deviation_px
        if np.count_nonzero(good) == n and not g.take(good).near_border(w, h, margin).any():
            complete.append(k)
    # Other markers: other groups with at least a quadrilateral of circle-like blobs.
    markers = counts >= 4

    def others(k: int) -> int:
        return int(np.count_nonzero(markers)) - int(markers[k])

    if not complete:  # judge the fullest group (nearest the hint on ties) like a single marker
        k = min(range(len(groups)), key=lambda i: (-counts[i], dist[i]))
        return _measure_group(grey, camera, layout, cfg, groups[k], others(k))
    first: RefusedView | None = None
    for k in sorted(complete, key=lambda i: dist[i]):
        try:
            return _measure_group(grey, camera, layout, cfg, groups[k], others(k))
        except RefusedView as exc:
            first = first or exc
    assert first is not None
    raise first


def _measure_group(
    grey: np.ndarray,
    camera: CameraModel,
    layout: MarkerLayout,
    cfg: DetectorConfig,
    sized: _Candidates,
    other_markers: int,
) -> Detection:
    """Judge, identify and measure the circles of one marker (one group of candidates)."""
    h, w = grey.shape
    n = layout.count
    margin = _border_margin(cfg)
    is_good = sized.deviation <= cfg.max_edge_deviation_px
    good, bad = sized.take(is_good), sized.take(~is_good)
    semi_minor = good.ell[:, 3] if len(good) else np.zeros(1)
    axis_ratio = good.ell[:, 3] / good.ell[:, 2] if len(good) else np.ones(1)
    # Size and tilt first: tiny or grazing views also lose circles, and "move closer" or
    # "view more square-on" is the useful advice then.
    med_minor, med_ratio = _median(semi_minor), _median(axis_ratio)
    if len(good) >= n // 2 and med_minor < cfg.min_semi_minor_px:
        raise RefusedView(
            "too_small",
            f"circles are {med_minor:.1f} px across their semi-minor axes (< {cfg.min_semi_minor_px}); move closer",
        )
    if len(good) >= n // 2 and med_ratio < cfg.min_axis_ratio:
        tilt = math.degrees(math.acos(min(1.0, med_ratio)))
        raise RefusedView(
            "too_oblique",
            f"circles are foreshortened to {med_ratio:.2f} (≈{tilt:.0f}° tilt, "
            f"limit {math.degrees(math.acos(cfg.min_axis_ratio)):.0f}°)",
        )
    if len(good) != n or good.near_border(w, h, margin).any():
        near = int(np.count_nonzero(sized.near_border(w, h, margin)))
        if near or len(good) < n and _plate_touches_border(grey):
            raise RefusedView("partial", _partial_detail(len(good), n, near, margin))
        if len(bad):
            raise RefusedView(
                "occluded",
                f"found {len(good)} of {n} circles; {len(bad)} misshapen (edge deviates "
                f"{bad.deviation.max():.1f} px from an ellipse)",
            )
        if len(good) > n:
            raise RefusedView(
                "not_identified",
                f"{len(good)} circle-like blobs for {n} circles (dark spots on the plate?)",
            )
        raise RefusedView("occluded", f"found {len(good)} of {n} circles")
    if semi_minor.min() < cfg.min_semi_minor_px:
        raise RefusedView(
            "too_small",
            f"smallest circle is {semi_minor.min():.1f} px across its semi-minor axis "
            f"(< {cfg.min_semi_minor_px}); move closer",
        )
    if axis_ratio.min() < cfg.min_axis_ratio:
        tilt = math.degrees(math.acos(min(1.0, axis_ratio.min())))
        raise RefusedView(
            "too_oblique",
            f"circles are foreshortened to {axis_ratio.min():.2f} (≈{tilt:.0f}° tilt, limit "
            f"{math.degrees(math.acos(cfg.min_axis_ratio)):.0f}°)",
        )
    order, h_rms, quad_area = identify(
        good.ell[:, :2],
        good.area,
        layout,
        anchor_ratio=cfg.anchor_ratio,
        max_homography_rms_px=cfg.max_homography_rms_px,
    )
    ellipses = good.ell[order]
    centres, blur, gap = _grey_centroids(grey, ellipses, cfg.roi_grow_px)
    if not np.all(np.isfinite(blur)):
        k = int(np.argmax(~np.isfinite(blur)))
        raise RefusedView("occluded", f"circle {k} has no contrast in its grey-level window")
    if gap.min() < cfg.min_gap_px:
        raise RefusedView(
            "too_oblique",
            f"circles {gap.min():.1f} px apart (< {cfg.min_gap_px}); view more square-on",
        )
    blur_med = _median(blur)
    if blur_med > cfg.max_blur_sigma_px:
        raise RefusedView("blurred", f"edge spread {blur_med:.2f} px sigma > {cfg.max_blur_sigma_px} px")
    edge = ellipses[:, :2].copy()
    ideal = camera.undistort_pixels(centres) if camera.has_distortion else centres.copy()
    quality = DetectionQuality(
        circles_found=n,
        circles_expected=n,
        marker_area_fraction=quad_area / float(w * h),
        min_semi_minor_px=float(semi_minor.min()),
        min_axis_ratio=float(axis_ratio.min()),
        blur_sigma_px=blur_med,
        max_edge_deviation_px=float(good.deviation.max()),
        homography_rms_px=h_rms,
        centroid_edge_rms_px=float(np.sqrt(np.mean(np.sum((centres - edge) ** 2, axis=1)))),
        other_markers=other_markers,
    )
    for a in (centres, ideal, edge, ellipses):
        a.setflags(write=False)
    return Detection(centres, ideal, edge, ellipses, quality, (w, h), layout)


def _partial_detail(found: int, n: int, near: int, margin: float) -> str:
    """What a ``partial`` refusal saw: ``found`` well-shaped circles of ``n``, ``near`` blobs within
    ``margin`` px of the image border (0: none, the plate itself runs off the image)."""
    border = f"within {margin:.1f} px of the image border"
    if near and found >= n:
        return f"all {n} circles found, but {near} lie {border} (too close to measure): centre the marker"
    if near:
        return f"found {found} of {n} circles, {near} of them {border}: the marker is cut by the frame"
    return f"found {found} of {n} circles and the plate runs off the image: the marker is cut by the frame"


def _plate_touches_border(grey: np.ndarray) -> bool:
    # Cheap test used only to word a refusal: is there bright plate on the image border?
    edge = np.concatenate([grey[0], grey[-1], grey[:, 0], grey[:, -1]])
    return bool(np.mean(edge > 200) > 0.02)


def draw_overlay(
    image: np.ndarray,
    detection: Detection | None,
    *,
    T_C_T: np.ndarray | None = None,
    camera: CameraModel | None = None,
    refusal: RefusedView | None = None,
    axis_length: float = 0.04,
) -> np.ndarray:
    """RGB overlay for the UI: circles, ids, marker axes (x red, y green, z blue), status text.

    Args:
        image: the analysed image (grey or RGB uint8).
        detection: the detection, or None (then only the refusal text is drawn).
        T_C_T: optional marker pose in the camera (4x4, metres) to draw the axes.
        camera: needed with ``T_C_T`` (projection with distortion).
        refusal: optional refusal to print.
        axis_length: length of the drawn axes in metres.
    """
    grey = to_grey(image)
    out = cv2.cvtColor(grey, cv2.COLOR_GRAY2RGB)
    if detection is not None:
        for i, (e, c) in enumerate(zip(detection.ellipses, detection.centres_px, strict=True)):
            cv2.ellipse(
                out,
                (int(round(e[0] * 16)), int(round(e[1] * 16))),
                (int(round(e[2] * 16)), int(round(e[3] * 16))),
                math.degrees(e[4]),
                0,
                360,
                (0, 200, 255),
                1,
                cv2.LINE_AA,
                4,
            )
            p = (int(round(c[0])), int(round(c[1])))
            cv2.drawMarker(out, p, (255, 0, 255), cv2.MARKER_CROSS, 6, 1)
            cv2.putText(
                out,
                str(i),
                (p[0] + 4, p[1] - 4),
                cv2.FONT_HERSHEY_SIMPLEX,
                0.35,
                (255, 128, 0),
                1,
                cv2.LINE_AA,
            )
    if T_C_T is not None:
        if camera is None:
            raise InputError("draw_overlay: T_C_T needs camera")
        T = np.asarray(T_C_T, dtype=float)
        pts = np.array([[0, 0, 0], [axis_length, 0, 0], [0, axis_length, 0], [0, 0, axis_length]])
        pc = (T[:3, :3] @ pts.T).T + T[:3, 3]
        if np.all(pc[:, 2] > 1e-3):
            px = camera.project(pc)
            o = tuple(int(v) for v in np.round(px[0]))
            for k, col in ((1, (255, 0, 0)), (2, (0, 255, 0)), (3, (0, 0, 255))):
                cv2.line(out, o, tuple(int(v) for v in np.round(px[k])), col, 2, cv2.LINE_AA)
    if refusal is not None:
        cv2.putText(
            out,
            f"REFUSED: {refusal.reason}",
            (8, 20),
            cv2.FONT_HERSHEY_SIMPLEX,
            0.55,
            (255, 40, 40),
            1,
            cv2.LINE_AA,
        )
    return out
