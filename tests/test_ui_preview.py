"""The preview drawing's maths (`app.ui.preview`) and the panel's mirroring rule (`app.ui.panel.Mirror`)."""

import numpy as np
import pytest

from app.ui.panel import Mirror
from app.ui.preview import AUTO_MAX_DRAWN_M, AUTO_MAX_INTO_PLATE_M, build, dashed, factor_value, hole_errors


def _preview(err_unc_m: float, err_comp_m: float):
    theory = np.array([[0.0, 1.9, 1.0], [0.1, 1.9, 1.0], [0.1, 1.9, 1.1], [0.0, 1.9, 1.1]])
    shift = np.array([1.0, 0.0, 0.0])
    paths = {
        "theoretical": theory,
        "uncompensated": theory + err_unc_m * shift,
        "compensated": theory + err_comp_m * shift,
    }
    return paths, {k: v.copy() for k, v in paths.items()}


def test_auto_factor_fits_the_shown_errors() -> None:
    _, holes = _preview(0.012, 0.00002)
    errors = hole_errors(holes)
    both = factor_value("auto", errors, {"theoretical", "uncompensated", "compensated"})
    assert both == 5.0 and both * 0.012 <= AUTO_MAX_DRAWN_M  # the next choice (×10) would draw 120 mm
    assert factor_value("auto", errors, {"compensated"}) == 1000.0  # 20 µm at ×5000 would be 100 mm
    assert factor_value("×200", errors, set()) == 200.0


def test_drawn_errors_are_magnified_and_the_view_faces_the_viewer() -> None:
    paths, holes = _preview(0.012, 0.00002)
    viewer = np.array([0.05, 1.2, 1.05])  # the tool, in front of the plate (plate at y = 1.9)
    d = build(paths, holes, "×200", {"theoretical", "uncompensated", "compensated"}, viewer)
    drawn = d.vectors["compensated"][:, 1] - d.vectors["compensated"][:, 0]
    assert np.allclose(drawn, 200 * 0.00002 * np.array([1.0, 0.0, 0.0]))
    assert [t for _, t in d.hole_labels] == ["h1", "h2", "h3", "h4"]
    assert np.allclose(d.look_at, holes["theoretical"].mean(axis=0))
    assert d.camera_position[1] < 1.9 - 0.3  # on the viewer's side of the plate, away from it


def test_dashed_keeps_every_other_piece() -> None:
    seg = np.array([[[0.0, 0.0, 0.0], [0.1, 0.0, 0.0]], [[0.1, 0.0, 0.0], [0.1, 0.1, 0.0]]])
    dashes = dashed(seg, 0.01)
    lengths = np.linalg.norm(dashes[:, 1] - dashes[:, 0], axis=1)
    assert len(dashes) == 10 and lengths == pytest.approx(np.full(10, 0.01))
    assert dashed(seg[:0], 0.01).shape == (0, 2, 3)


class _Control:
    """A stand-in for a viser input handle: only its ``value`` attribute."""

    def __init__(self, value: object) -> None:
        self.value = value


def test_mirror_never_undoes_a_click_the_server_has_not_seen() -> None:
    box = _Control(False)
    mirror = Mirror(box)  # type: ignore[arg-type]
    box.value = True  # the user's click arrived; the server still reads False (stale)
    mirror.follow(False)
    assert box.value is True
    mirror.settle(True)  # the click handed on: the server's value is now True
    mirror.follow(False)  # the server changed it (an e-stop reset): the box follows
    assert box.value is False


def test_auto_draws_each_path_apart_with_arrows_labelled_in_mm() -> None:
    """Issue 20 item 1: at the default ("auto") the compensated residuals (20 µm) are drawn apart
    from the theoretical path even with the uncompensated errors (12 mm) shown."""
    paths, holes = _preview(0.012, 0.00002)
    d = build(paths, holes, "auto", {"theoretical", "uncompensated", "compensated"}, np.array([0.05, 1.2, 1.05]))
    assert d.factors == {"uncompensated": 5.0, "compensated": 1000.0}
    for kind in ("uncompensated", "compensated"):
        drawn = np.linalg.norm(d.holes[kind] - holes["theoretical"], axis=1)
        assert np.all(drawn > 0.015) and np.all(drawn <= AUTO_MAX_DRAWN_M)  # 6 cm and 2 cm apart
        assert d.arrowheads[kind].shape == (8, 2, 3)
        assert np.allclose(d.arrowheads[kind][:, 0], np.repeat(d.holes[kind], 2, axis=0))  # heads at the tips
    assert [t for _, t in d.error_labels["uncompensated"]] == ["12.00 mm"] * 4
    assert [t for _, t in d.error_labels["compensated"]] == ["0.020 mm"] * 4
    assert d.factors_text() == "uncompensated ×5, compensated ×1000"
    assert build(paths, holes, "×200", set(), np.array([0.05, 1.2, 1.05])).factors_text() == "×200"


def test_auto_keeps_depth_errors_in_front_of_the_plate() -> None:
    """The compensated residuals are mostly depth (the walk measured 12-48 µm, 97 % along z_T, into
    the plate): at ×1000 the plate hid the drawn path. Auto bounds the drawn depth into the plate by
    `AUTO_MAX_INTO_PLATE_M`; the same error toward the viewer may be drawn ×1000."""
    theory = np.array([[0.0, 1.9, 1.0], [0.1, 1.9, 1.0], [0.1, 1.9, 1.1], [0.0, 1.9, 1.1]])  # plate at y = 1.9
    viewer = np.array([0.05, 1.2, 1.05])
    for sign, expected in ((1.0, 200.0), (-1.0, 1000.0)):  # +y: into the plate, away from the viewer
        error = sign * 46e-6 * np.array([0.0, 1.0, 0.0])
        paths = {
            "theoretical": theory,
            "uncompensated": theory + 0.012 * np.array([1.0, 0, 0]),
            "compensated": theory + error,
        }
        holes = {k: v.copy() for k, v in paths.items()}
        d = build(paths, holes, "auto", {"theoretical", "uncompensated", "compensated"}, viewer)
        assert d.factors["compensated"] == expected
        depth = (d.holes["compensated"] - theory) @ np.array([0.0, 1.0, 0.0])
        assert np.all(depth <= AUTO_MAX_INTO_PLATE_M)
