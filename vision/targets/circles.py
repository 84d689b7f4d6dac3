"""OpenCV circle grids (``acircles``, ``circles``) on any background: local thresholds, OpenCV's
grid finder for the order, our grey-weighted centroid for the centres.

1. *Local threshold*: a global (Otsu) level on the whole image misses circles against a textured
   or unevenly lit background, so each pixel is compared with the mean of its neighbourhood
   (``cv2.adaptiveThreshold``). The neighbourhood must be larger than a circle, whose size is not
   known beforehand: a few block sizes are tried, largest first, until the grid is found.
   ``light-on-dark`` boards are inverted first, so the circles are always the dark blobs.
2. *Candidates*: the dark blobs' contours, kept when an ellipse fits them (the radial deviation
   test of `vision.detect`) and they are not tiny.
3. *Order*: the kept ellipses are drawn, clean, on a blank canvas, and ``cv2.findCirclesGrid``
   (the well-kept grid finder, with its perspective-tolerant clustering) orders them; every grid
   point is then matched to its ellipse. Blobs of the texture that are not on the grid drop out
   there. When clutter still defeats it, only the blobs whose surroundings are as bright as the
   board's paper are kept and the grid is searched again.
4. *Sub-pixel centres*: `vision.detect`'s grey-weighted centroid core (shading plane removed,
   window grown past the edge ellipse), which measures the centre of the imaged *ellipse*; the
   perspective offset from the projected circle centre is removed in `vision.targets.pose`.

Refusals (`RefusedView`): ``no_marker`` (no circle-like blobs), ``partial`` (grid not found with
blobs cut by the image border), ``not_identified`` (blobs, but not this grid), ``occluded`` (a
circle without contrast in its window), ``too_oblique`` (the edges of neighbouring circles overlap).
"""

from __future__ import annotations

from dataclasses import replace

import cv2
import numpy as np

from vision.detect import _ellipse_deviations, _grey_centroids, _surround_level
from vision.exceptions import RefusedView
from vision.targets.spec import TargetSpec

MAX_EDGE_DEVIATION_PX = 1.2
"""Same limit as `vision.detect.DetectorConfig.max_edge_deviation_px` (intact circles 0.5–0.85 px) for
small circles; large ones may deviate by `MAX_EDGE_DEVIATION_FRACTION` of their semi-major axis (lens
distortion bends a big circle's image away from an ellipse; the grid finder, not this test,
rejects what does not belong)."""
MAX_EDGE_DEVIATION_FRACTION = 0.05
MIN_SEMI_MINOR_PX = 2.0
ROI_GROW_PX = 2.5
THRESHOLD_OFFSET = 6
"""Grey levels below the local mean a pixel must be to count as dark (keeps flat paper quiet)."""


def _blobs(grey: np.ndarray, block: int) -> tuple[np.ndarray, bool]:
    """Dark, elliptical blobs at one threshold block size: (M, 5) ellipses, and whether a dark blob
    of their size is cut by the image border (a circle of the board half out of the frame)."""
    binary = cv2.adaptiveThreshold(
        grey, 255, cv2.ADAPTIVE_THRESH_MEAN_C, cv2.THRESH_BINARY_INV, block, THRESHOLD_OFFSET
    )
    contours, _ = cv2.findContours(binary, cv2.RETR_LIST, cv2.CHAIN_APPROX_NONE)
    contours = [c for c in contours if len(c) >= 12]
    none = np.zeros((0, 5))
    if not contours:
        return none, False
    fits = [cv2.fitEllipseDirect(c) for c in contours]
    ell = np.array(
        [
            (u, v, 0.5 * max(d1, d2), 0.5 * min(d1, d2), np.radians(ang + (90.0 if d2 > d1 else 0.0)))
            for (u, v), (d1, d2), ang in fits
        ]
    )
    ok = np.isfinite(ell).all(axis=1) & (ell[:, 3] >= MIN_SEMI_MINOR_PX) & (ell[:, 3] >= 0.3 * ell[:, 2])
    area = np.array([cv2.contourArea(c) for c in contours])
    # A filled blob: the contour encloses about the ellipse's area (rings and curves do not).
    ok &= np.abs(area / np.maximum(np.pi * ell[:, 2] * ell[:, 3], 1e-9) - 1.0) < 0.25
    idx = np.flatnonzero(ok)
    if idx.size == 0:
        return none, False
    pts = np.concatenate([contours[i].reshape(-1, 2) for i in idx])
    counts = np.array([len(contours[i]) for i in idx])
    dev = _ellipse_deviations(pts, counts, ell[idx])
    keep = idx[dev <= np.maximum(MAX_EDGE_DEVIATION_PX, MAX_EDGE_DEVIATION_FRACTION * ell[idx, 2])]
    if keep.size == 0:
        return none, False
    # Cut circles: dark blobs touching the border with 0.1–1.2x the area of a kept blob.
    h, w = grey.shape
    med = float(np.median(area[keep]))
    boxes = np.array([cv2.boundingRect(c) for c in contours])
    x, y, bw, bh = boxes.T
    at_border = (x <= 1) | (y <= 1) | (x + bw >= w - 1) | (y + bh >= h - 1)
    cut = bool(np.any(at_border & (area > 0.1 * med) & (area < 1.2 * med)))
    return ell[keep], cut


def _grid_order(ell: np.ndarray, shape: tuple[int, int], spec: TargetSpec) -> np.ndarray | None:
    """Indices into ``ell`` in grid order (``spec``'s point ids), or None when no grid is found."""
    h, w = shape
    # Canvas: the ellipses, filled black on white. Its scale gives the n-th largest blob (the
    # grid's smallest circle when the grid holds the largest blobs) a radius of 10 px: blobs 30x
    # smaller in area than that fall under the blob detector's minimum area and drop out, which
    # keeps texture specks out of the grid search (it is quadratic in the blobs). The canvas is
    # capped at 6 Mpx.
    n = spec.cols * spec.rows
    r_ref = float(np.sqrt(np.sort(ell[:, 2] * ell[:, 3])[::-1][n - 1]))
    scale = min(10.0 / max(r_ref, 1e-3), float(np.sqrt(6e6 / (w * h))))
    cw, ch = int(w * scale) + 1, int(h * scale) + 1
    canvas = np.full((ch, cw), 255, np.uint8)
    for u, v, a, b, th in ell:
        cv2.ellipse(
            canvas, ((u * scale, v * scale), (2 * a * scale, 2 * b * scale), np.degrees(th)), 0, -1, cv2.LINE_AA
        )
    params = cv2.SimpleBlobDetector_Params()
    params.minArea = 10.0
    params.maxArea = float(cw * ch) / 4
    params.filterByConvexity = False
    params.filterByInertia = False
    params.minDistBetweenBlobs = 1.0
    detector = cv2.SimpleBlobDetector_create(params)
    flag = cv2.CALIB_CB_ASYMMETRIC_GRID if spec.kind == "acircles" else cv2.CALIB_CB_SYMMETRIC_GRID
    found, centres = cv2.findCirclesGrid(canvas, (spec.cols, spec.rows), flags=flag, blobDetector=detector)
    if not found:
        found, centres = cv2.findCirclesGrid(
            canvas, (spec.cols, spec.rows), flags=flag | cv2.CALIB_CB_CLUSTERING, blobDetector=detector
        )
    if not found:
        return None
    grid = centres.reshape(-1, 2) / scale
    d = np.linalg.norm(grid[:, None, :] - ell[None, :, :2], axis=2)
    order = np.argmin(d, axis=1)
    if len(set(order.tolist())) != len(order) or np.any(d[np.arange(len(order)), order] > 0.5 * ell[order, 3]):
        return None
    return order


def block_sizes(shape: tuple[int, int]) -> list[int]:
    """Odd threshold block sizes tried, largest first (a circle must fit well inside one)."""
    m = min(shape)
    out = []
    for k in (6, 12, 24):
        b = max(int(m / k) | 1, 11)
        if b not in out:
            out.append(b)
    return out


def detect_circle_grid(grey: np.ndarray, spec: TargetSpec) -> tuple[np.ndarray, np.ndarray]:
    """Centres (n, 2) px in point-id order and their edge ellipses (n, 5) (u, v, a, b, angle rad).

    Raises:
        RefusedView: see the module doc. When the grid is found only with the other polarity,
            the refusal says so (``not_identified``), instead of what the stated polarity met
            (on a light-on-dark board read as dark-on-light, the gaps between the circles can
            form a grid with no contrast: "occluded").
    """
    try:
        return _detect(grey, spec)
    except RefusedView as refused:
        other = "dark-on-light" if spec.polarity == "light-on-dark" else "light-on-dark"
        try:
            _detect(grey, replace(spec, polarity=other))
        except RefusedView:
            raise refused from None
        raise RefusedView(
            "not_identified",
            f"no {spec.polarity} {spec.cols} x {spec.rows} {spec.kind} grid, but a {other} one: "
            f'set "polarity": "{other}" in the target',
        ) from None


def _detect(grey: np.ndarray, spec: TargetSpec) -> tuple[np.ndarray, np.ndarray]:
    g = 255 - grey if spec.polarity == "light-on-dark" else grey
    h, w = g.shape
    n = spec.cols * spec.rows
    most, cut = 0, False
    kept: list[np.ndarray] = []
    for block in block_sizes((h, w)):
        ell, cut_here = _blobs(g, block)
        kept.append(ell)
        order = _grid_order(ell, (h, w), spec) if len(ell) >= n else None
        if order is None and len(ell) > n:
            # Clutter: keep the blobs that sit on paper as bright as the board's (the n-th
            # brightest surroundings set the level), as `vision.detect` does for its marker.
            level = _surround_level(g, ell)
            bright = np.flatnonzero(level >= 0.85 * np.sort(level)[::-1][n - 1])
            sub = _grid_order(ell[bright], (h, w), spec) if n <= len(bright) < len(ell) else None
            order = None if sub is None else bright[sub]
        if order is None:
            if len(ell) > most:
                most, cut = len(ell), cut_here
            continue
        ell = ell[order]
        centres, spread, gap = _grey_centroids(g, ell, ROI_GROW_PX)
        if not np.all(np.isfinite(spread)):
            k = int(np.argmax(~np.isfinite(spread)))
            raise RefusedView("occluded", f"circle {k} has no contrast in its grey-level window")
        # Only circles whose edge ellipses overlap are refused: closer than 2 px the weight windows
        # are shrunk (`_grey_centroids`), and a public 320 x 240 photo of a 6 x 6 grid whose circles
        # are 1.2 px apart fits at 0.30 px like the set's other views (OpenCV: 0.296 px); the pose
        # fit's RMS judges such a view, not a fixed gap.
        if gap.min() < 0.0:
            raise RefusedView("too_oblique", f"circle edges overlap ({gap.min():.1f} px apart); view more square-on")
        return centres, ell
    salvaged = _opencv_grid(g, spec, kept)
    if salvaged is not None:
        return salvaged
    if most == 0:
        raise RefusedView("no_marker", f"no {spec.polarity} circles found")
    if cut:
        raise RefusedView(
            "partial", f"no {spec.cols} x {spec.rows} {spec.kind} grid; circles are cut by the image border"
        )
    raise RefusedView(
        "not_identified",
        f"{most} circle-like blobs, but no {spec.cols} x {spec.rows} {spec.kind} grid among them "
        "(another target, occluded or the wrong polarity?)",
    )


MIN_OWN_FRACTION = 0.8
"""`_opencv_grid` keeps OpenCV's grid only when at least this share of its points are our ellipses."""


def _opencv_grid(g: np.ndarray, spec: TargetSpec, kept: list[np.ndarray]) -> tuple[np.ndarray, np.ndarray] | None:
    """Plain ``cv2.findCirclesGrid`` (OpenCV's default blob detector) when our candidates miss
    the grid: a circle cut by the image border, or one printed larger (robot_cal_tools' 10 x 10
    board marks its origin with a dot of twice the diameter; in its view 2 that dot touches the
    border, our ellipse test drops it, and the view was refused while OpenCV measures it at
    0.65 px like the set's others). Points that are our ellipses get our grey centroids; the
    others (at most 1 − `MIN_OWN_FRACTION`) keep OpenCV's blob centre, with a stand-in circle of
    the median size for the pose's eccentricity correction. None when OpenCV finds no grid."""
    flag = cv2.CALIB_CB_ASYMMETRIC_GRID if spec.kind == "acircles" else cv2.CALIB_CB_SYMMETRIC_GRID
    found, centres = cv2.findCirclesGrid(g, (spec.cols, spec.rows), flags=flag)
    if not found:
        return None
    grid = centres.reshape(-1, 2).astype(float)
    best: tuple[np.ndarray, np.ndarray] | None = None
    for ell in kept:
        if len(ell) == 0:
            continue
        d = np.linalg.norm(grid[:, None, :] - ell[None, :, :2], axis=2)
        near = np.argmin(d, axis=1)
        own = d[np.arange(len(grid)), near] <= 0.5 * ell[near, 3]
        if own.sum() < MIN_OWN_FRACTION * len(grid) or len(set(near[own].tolist())) != int(own.sum()):
            continue
        if best is None or own.sum() > best[0].sum():
            best = (own, ell[near])
    if best is None:
        return None
    own, ell = best
    ell = ell.copy()
    a, b = float(np.median(ell[own, 2])), float(np.median(ell[own, 3]))
    ell[~own] = np.column_stack([grid[~own], np.full((int((~own).sum()), 3), [a, b, 0.0])])
    centres_out = grid.copy()
    c, spread, gap = _grey_centroids(g, ell[own], ROI_GROW_PX)
    if not np.all(np.isfinite(spread)) or gap.min() < 0.0:
        return None
    centres_out[own] = c
    return centres_out, ell
