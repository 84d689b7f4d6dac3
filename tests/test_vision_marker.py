"""Marker layout, texture and SVG: one layout, read consistently by all three."""

from __future__ import annotations

import xml.etree.ElementTree as ET

import cv2
import numpy as np
import pytest

from vision.exceptions import InputError
from vision.marker import DEFAULT_LAYOUT, grid_layout, marker_svg, marker_texture


def test_layout_is_asymmetric_and_large_enough():
    lay = DEFAULT_LAYOUT
    assert lay.count >= 9
    # Exactly one circle differs in size, and it is a grid corner: no rotation of the grid
    # maps the layout onto itself.
    big = np.flatnonzero(lay.radii != np.median(lay.radii))
    assert big.tolist() == [lay.anchor]
    assert lay.anchor in lay.corner_ids
    # Smallest circle at 0.5 m with f = 443.405 px spans >= 5 px radius.
    assert lay.radii.min() / 0.5 * 443.405 >= 5.0
    # Centred on the origin; every circle inside the plate with a white border.
    assert np.allclose(lay.centres.mean(axis=0), 0.0)
    half = np.array(lay.plate_size) / 2
    assert np.all(np.abs(lay.centres) + lay.radii[:, None] < half - 0.004)


def test_ids_run_row_by_row_from_anchor():
    lay = DEFAULT_LAYOUT
    for i in range(lay.count):
        col, row = lay.grid_index(i)
        assert np.allclose(
            lay.centres[i],
            [(col - (lay.cols - 1) / 2) * lay.pitch, (row - (lay.rows - 1) / 2) * lay.pitch],
        )
    assert np.all(lay.centres[0] < 0)  # anchor top-left: x < 0, y < 0 (y down)


def test_texture_scale_and_pixel_mapping():
    tex = marker_texture(metres_per_pixel=1e-4)
    lay = DEFAULT_LAYOUT
    h, w = tex.image.shape
    assert (w * 1e-4, h * 1e-4) == pytest.approx(lay.plate_size)
    dark = (255 - tex.image).astype(np.float64)
    n, labels = cv2.connectedComponents((tex.image < 128).astype(np.uint8))
    assert n - 1 == lay.count
    inv = np.linalg.inv(tex.pixel_to_marker)
    for (x, y), r in zip(lay.centres, lay.radii, strict=True):
        c, rr, _ = inv @ [x, y, 1.0]
        s = int(r / 1e-4) + 3
        roi = dark[int(rr) - s : int(rr) + s + 2, int(c) - s : int(c) + s + 2]
        yy, xx = np.mgrid[: roi.shape[0], : roi.shape[1]]
        cx = (roi * xx).sum() / roi.sum() + int(c) - s
        cy = (roi * yy).sum() / roi.sum() + int(rr) - s
        # The grey centroid of each drawn circle maps back to the layout centre (< 0.01 px).
        assert tex.pixel_to_marker @ [cx, cy, 1.0] == pytest.approx([x, y, 1.0], abs=1e-6)
        area = roi.sum() / 255.0 * 1e-8
        assert area == pytest.approx(np.pi * r * r, rel=2e-3)


def test_texture_refuses_non_integer_pixel_count():
    with pytest.raises(InputError, match="whole number"):
        marker_texture(metres_per_pixel=0.7e-4)


def test_svg_true_scale():
    svg = marker_svg()
    root = ET.fromstring(svg.split("\n", 1)[1])
    ns = {"s": "http://www.w3.org/2000/svg"}
    assert root.get("width").endswith("mm")
    vb = [float(v) for v in root.get("viewBox").split()]
    assert vb[2] == pytest.approx(float(root.get("width")[:-2]))  # 1 user unit = 1 mm
    circles = root.findall("s:circle", ns)
    lay = DEFAULT_LAYOUT
    assert len(circles) == lay.count
    w, h = (d * 1e3 for d in lay.plate_size)
    got = np.array([[float(c.get("cx")), float(c.get("cy")), float(c.get("r"))] for c in circles])
    want = np.column_stack([lay.centres * 1e3 + [w / 2, h / 2], lay.radii * 1e3])
    assert np.allclose(got, want, atol=1e-3)


@pytest.mark.parametrize(
    "kwargs",
    [dict(cols=2), dict(radius=0.02), dict(anchor_radius=0.0065), dict(margin=0.005)],
)
def test_grid_layout_rejects_bad_geometry(kwargs):
    with pytest.raises(InputError, match="grid_layout"):
        grid_layout(**kwargs)
