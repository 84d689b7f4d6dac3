"""The compensation preview in the 3D scene: three paths told apart, magnified errors, labels, focus.

The theoretical, uncompensated and compensated tool-tip paths lie millimetres (or micrometres)
apart at 2 m from the robot, so they are drawn (all in the world frame W, metres):

* the theoretical path at true scale, solid green, with a label per hole ("h1" ...);
* the uncompensated (dashed magenta) and compensated (solid blue) paths magnified about it: every
  point ``p`` is drawn at ``p_theory + factor * (p - p_theory)``;
* per hole and executed path, an error arrow from the theoretical hole to the magnified executed
  hole, labelled with the error's true size in mm; a label names the factors ("errors ×5").

The factor is the operator's (`FACTOR_CHOICES`). "auto" (the default) gives each executed path its
own factor: the largest choice that draws its longest error arrow within `AUTO_MAX_DRAWN_M`, and no
error deeper into the plate than `AUTO_MAX_INTO_PLATE_M` (where the plate would hide it). One
shared factor would draw the compensated residuals (tens of µm) on the theoretical path whenever
the uncompensated errors (mm) are shown; the arrows' mm labels keep the sizes honest. A fixed
choice applies to both paths. Pure numpy here; `app.ui.scene` hands the result to viser.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

PATH_KINDS = ("theoretical", "uncompensated", "compensated")

PATH_COLOURS = {
    "theoretical": (40, 170, 60),
    "uncompensated": (230, 30, 200),
    "compensated": (20, 110, 255),
}
"""RGB per path: green where the holes are meant to be, magenta the uncorrected, blue the corrected
(colours that no part of the cell has, so a screenshot can tell them apart)."""

COLOUR_NAMES = {"theoretical": "green", "uncompensated": "magenta", "compensated": "blue"}
"""The words for `PATH_COLOURS` that the legend, the Results table and the help use."""

PATH_STYLES = {"theoretical": "solid, thick", "uncompensated": "dashed", "compensated": "solid, with dots"}


FACTOR_CHOICES = ("auto", "×1", "×5", "×10", "×50", "×200", "×1000", "×5000", "×20000")
"""The magnification control's choices ("auto": a factor per executed path, see the module doc)."""

AUTO_MAX_DRAWN_M = 0.08
"""Auto magnification: the longest error arrow of a path is drawn at most this long (m)."""

AUTO_MAX_INTO_PLATE_M = 0.015
"""Auto magnification: an error's component into the plate (away from the viewer, along the holes'
plane normal) is drawn at most this deep, m: half the 30 mm approach stand-off
(`robot.job.APPROACH_DISTANCE`). The compensated residuals are mostly depth (the camera's weakest
direction): at ×1000 they put the drawn approach moves up to 48 mm into the plate, hidden by it, and
the drawn drill strokes on the theoretical ones; the blue path had no pixels of its own."""

ARROW_HEAD_M = 0.012
"""Length of an error arrow's head (each of its two barbs), m; shorter for a shorter arrow."""

DASH_M = 0.012
"""Dash (and gap) length of the dashed path, m."""


@dataclass(frozen=True)
class PreviewDrawing:
    """What the scene draws for one preview at one magnification (all W, metres).

    Attributes:
        factors: executed kind -> the magnification its path and arrows are drawn with.
        segments: kind -> (S, 2, 3) line segments (dashed for the uncompensated path).
        holes: kind -> (H, 3) drawn hole points (magnified for the executed paths).
        vectors: kind -> (H, 2, 3) error arrow shafts, theoretical hole -> drawn hole (executed kinds).
        arrowheads: kind -> (2H, 2, 3) the two barbs of each arrow's head, at the drawn hole.
        hole_labels: (H, 3) positions of the hole labels, and their texts.
        error_labels: kind -> per hole (position at the arrow tip, true error "4.87 mm").
        look_at, camera_position: a view onto the holes from the robot's side of the plate.
    """

    factors: dict[str, float]
    segments: dict[str, np.ndarray]
    holes: dict[str, np.ndarray]
    vectors: dict[str, np.ndarray]
    arrowheads: dict[str, np.ndarray]
    hole_labels: tuple[tuple[np.ndarray, str], ...]
    error_labels: dict[str, tuple[tuple[np.ndarray, str], ...]]
    look_at: np.ndarray
    camera_position: np.ndarray

    def factors_text(self) -> str:
        """The factors in words, e.g. "uncompensated ×5, compensated ×1000" (or "×200" if shared)."""
        values = set(self.factors.values())
        if len(values) == 1:
            return f"×{values.pop():g}"
        return ", ".join(f"{kind} ×{f:g}" for kind, f in self.factors.items())


def factor_value(
    choice: str, errors_m: dict[str, np.ndarray], shown: set[str], into_plate: np.ndarray | None = None
) -> float:
    """The magnification of a `FACTOR_CHOICES` entry; "auto" uses the shown kinds' hole errors (m):
    the largest choice that draws the longest within `AUTO_MAX_DRAWN_M` and, given ``into_plate``
    (a unit vector in W pointing into the plate, away from the viewer), every error's depth into
    the plate within `AUTO_MAX_INTO_PLATE_M`."""
    if choice != "auto":
        return float(choice.lstrip("×"))
    chosen = [np.asarray(e, dtype=float) for k, e in errors_m.items() if k in shown]
    longest = max((float(np.max(np.linalg.norm(e, axis=1))) for e in chosen), default=0.0)
    deepest = 0.0
    if into_plate is not None:
        deepest = max((float(np.max(e @ np.asarray(into_plate, dtype=float))) for e in chosen), default=0.0)
    fits = [
        f
        for f in (float(c.lstrip("×")) for c in FACTOR_CHOICES[1:])
        if f * longest <= AUTO_MAX_DRAWN_M and f * deepest <= AUTO_MAX_INTO_PLATE_M
    ]
    return max(fits, default=1.0)


def hole_errors(holes_W: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
    """Executed minus theoretical hole positions, kind -> (H, 3) m (executed kinds only)."""
    theory = np.asarray(holes_W["theoretical"], dtype=float)
    return {k: np.asarray(p, dtype=float) - theory for k, p in holes_W.items() if k != "theoretical"}


def build(
    paths_W: dict[str, np.ndarray],
    holes_W: dict[str, np.ndarray],
    choice: str,
    shown: set[str],
    viewer_W: np.ndarray,
) -> PreviewDrawing:
    """The drawing of a preview.

    Args:
        paths_W: kind -> (N, 3) tool-tip polyline in W; every kind has the same N (same waypoints).
        holes_W: kind -> (H, 3) drill points in W.
        choice: a `FACTOR_CHOICES` entry.
        shown: the kinds the operator shows (the auto factor fits only those).
        viewer_W: (3,) a point on the side of the plate the view should come from (the tool).
    """
    theory_path = np.asarray(paths_W["theoretical"], dtype=float)
    theory_holes = np.asarray(holes_W["theoretical"], dtype=float)
    errors = hole_errors(holes_W)
    viewer = np.asarray(viewer_W, dtype=float)
    look_at, position = _view_onto(theory_holes, viewer)
    into_plate = -_facing_normal(theory_holes, viewer)
    view_dir = look_at - position
    factors: dict[str, float] = {}
    segments, holes, vectors, heads, error_labels = {}, {"theoretical": theory_holes}, {}, {}, {}
    for kind in PATH_KINDS:
        if kind not in paths_W:
            continue
        factor = 1.0
        if kind != "theoretical":
            factor = factor_value(choice, {kind: errors[kind]}, {kind}, into_plate)
            factors[kind] = factor
        pts = theory_path + factor * (np.asarray(paths_W[kind], dtype=float) - theory_path)
        segs = np.stack([pts[:-1], pts[1:]], axis=1)
        segments[kind] = dashed(segs, DASH_M) if kind == "uncompensated" else segs
        if kind != "theoretical":
            holes[kind] = theory_holes + factor * errors[kind]
            vectors[kind] = np.stack([theory_holes, holes[kind]], axis=1)
            heads[kind] = arrow_heads(vectors[kind], view_dir)
            error_labels[kind] = tuple(
                (tip, f"{_mm_text(float(np.linalg.norm(e)))} mm")
                for tip, e in zip(holes[kind], errors[kind], strict=True)
            )
    labels = tuple((p, f"h{i + 1}") for i, p in enumerate(theory_holes))
    return PreviewDrawing(factors, segments, holes, vectors, heads, labels, error_labels, look_at, position)


def arrow_heads(shafts: np.ndarray, view_dir: np.ndarray) -> np.ndarray:
    """Two barbs per arrow (S, 2, 3) -> (2S, 2, 3), at each shaft's end, 25° off it, in the plane
    that holds the shaft and faces the viewer (``view_dir``, W), so the head is seen open."""
    out = []
    for start, end in shafts:
        along = end - start
        length = float(np.linalg.norm(along))
        if length < 1e-9:
            continue
        along = along / length
        side = np.cross(along, view_dir)
        if np.linalg.norm(side) < 1e-9:  # shaft along the view: any perpendicular
            side = np.cross(along, [0.0, 0.0, 1.0] if abs(along[2]) < 0.9 else [1.0, 0.0, 0.0])
        side = side / np.linalg.norm(side)
        barb = min(ARROW_HEAD_M, 0.35 * length)
        back = -np.cos(np.radians(25.0)) * along
        for sign in (1.0, -1.0):
            out.append([end, end + barb * (back + sign * np.sin(np.radians(25.0)) * side)])
    return np.asarray(out, dtype=float).reshape(-1, 2, 3)


def _mm_text(error_m: float) -> str:
    """An error in mm with the digits that matter: "4.87" for mm errors, "0.021" for µm residuals."""
    mm = error_m * 1e3
    return f"{mm:.2f}" if mm >= 0.1 else f"{mm:.3f}"


def dashed(segments: np.ndarray, dash: float) -> np.ndarray:
    """Every other ``dash``-long piece of a chain of (S, 2, 3) segments, as (S', 2, 3) segments.

    Pieces are cut at arc lengths k * dash along the chain (a piece across a corner is its chord)."""
    pts = np.vstack([segments[:, 0], segments[-1:, 1]]) if len(segments) else np.zeros((0, 3))
    if len(pts) < 2:
        return np.zeros((0, 2, 3))
    arc = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(pts, axis=0), axis=1))])
    cuts = np.append(np.arange(0.0, arc[-1], dash), arc[-1])
    at = np.stack([np.interp(cuts, arc, pts[:, i]) for i in range(3)], axis=1)
    return np.stack([at[:-1], at[1:]], axis=1)[::2]


def _facing_normal(holes_W: np.ndarray, viewer_W: np.ndarray) -> np.ndarray:
    """Unit normal of the holes' plane (W), pointing to the viewer's side."""
    centre = holes_W.mean(axis=0)
    normal = np.linalg.svd(holes_W - centre)[2][-1] if len(holes_W) >= 3 else viewer_W - centre
    normal = normal / np.linalg.norm(normal)
    return -normal if np.dot(normal, viewer_W - centre) < 0.0 else normal


def _view_onto(holes_W: np.ndarray, viewer_W: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """A camera look-at point and position framing the holes from the viewer's side of their plane."""
    centre = holes_W.mean(axis=0)
    spread = float(np.max(np.linalg.norm(holes_W - centre, axis=1))) if len(holes_W) > 1 else 0.1
    normal = _facing_normal(holes_W, viewer_W)
    up = np.array([0.0, 0.0, 1.0])
    above = up - np.dot(up, normal) * normal  # from a little above: the vertical paths stay apart
    above = above / np.linalg.norm(above) if np.linalg.norm(above) > 1e-6 else np.zeros(3)
    aside = np.cross(up, normal)  # and from one side, so the tool in front of the plate hides less
    aside = aside / np.linalg.norm(aside) if np.linalg.norm(aside) > 1e-6 else np.zeros(3)
    distance = max(0.6, 3.0 * spread)
    return centre, centre + distance * (0.8 * normal + 0.45 * aside + 0.4 * above)


def legend_html(drawing: PreviewDrawing, shown: set[str]) -> str:
    """The panel's legend: a swatch, the colour's name, the line style and the state per path, and
    the factors. The colour names are the ones the Results table uses."""
    rows = []
    for kind in PATH_KINDS:
        r, g, b = PATH_COLOURS[kind]
        dash = "dashed" if kind == "uncompensated" else "solid"
        state = "" if kind in shown else " (hidden)"
        rows.append(
            f'<div><span style="display:inline-block;width:28px;border-top:4px {dash} rgb({r},{g},{b});'
            f'vertical-align:middle;margin-right:6px"></span>{kind}: {COLOUR_NAMES[kind]}, '
            f"{PATH_STYLES[kind]}{state}</div>"
        )
    return (
        '<div style="font-size:0.85em">'
        + "".join(rows)
        + f"<div>Errors (paths and hole arrows) drawn magnified <b>{drawing.factors_text()}</b>; "
        "each arrow is labelled with its true size in mm; holes labelled h1…</div></div>"
    )
