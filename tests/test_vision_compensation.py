"""Compensation matrix M (best fit), its direction (paper eq. 8), and the error metrics."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation

from vision.compensation import apply_compensation, apply_to_points, fit_datums, fit_rigid
from vision.exceptions import InputError
from vision.marker import DEFAULT_LAYOUT
from vision.metrics import hole_errors_mm, mean_error_mm, orientation_error_deg, pose_error


def _T(rotvec, t) -> np.ndarray:
    M = np.eye(4)
    M[:3, :3] = Rotation.from_rotvec(rotvec).as_matrix()
    M[:3, 3] = t
    return M


def test_recovers_a_known_rigid_transform_exactly():
    P = np.column_stack([DEFAULT_LAYOUT.centres, np.zeros(DEFAULT_LAYOUT.count)]) + [1, 0.2, 0]
    M_true = _T([0.004, -0.003, 0.009], [0.005, -0.002, 0.003])
    fit = fit_rigid(P, apply_to_points(M_true, P))
    assert np.allclose(fit.M, M_true, atol=1e-12)
    assert fit.rms < 1e-12 and fit.max < 1e-12
    assert fit.residuals.shape == (len(P), 3)


def test_residual_report_with_noise():
    rng = np.random.default_rng(0)
    P = rng.uniform(-0.1, 0.1, (8, 3))
    M_true = _T([0.01, 0.02, -0.01], [0.003, 0.004, -0.005])
    Q = apply_to_points(M_true, P) + rng.normal(0, 20e-6, P.shape)
    Q[5] += [0.0, 0.0, 0.3e-3]  # one bad point shows up as the max
    fit = fit_rigid(P, Q)
    assert int(np.argmax(fit.distances)) == 5
    assert fit.max == pytest.approx(fit.distances.max())
    assert fit.rms == pytest.approx(np.sqrt(np.mean(fit.distances**2)))
    assert np.allclose(fit.residuals, Q - apply_to_points(fit.M, P))
    rep = fit.report_mm()
    assert rep["max_mm"] == pytest.approx(fit.max * 1e3)
    assert len(rep["points"]) == 8


def test_several_datums_one_fit():
    rng = np.random.default_rng(1)
    M_true = _T([0.0, 0.005, 0.005], [0.005, 0.005, 0.005])
    d1 = rng.uniform(-0.05, 0.05, (4, 3))
    d2 = rng.uniform(-0.05, 0.05, (4, 3)) + [1.5, 0.0, 0.0]
    fit = fit_datums([(d1, apply_to_points(M_true, d1)), (d2, apply_to_points(M_true, d2))])
    assert np.allclose(fit.M, M_true, atol=1e-12)
    assert fit.datum_index.tolist() == [0] * 4 + [1] * 4


def test_direction_of_m_matches_eq_8():
    # Station deviation D: the robot base really sits at T_W_B' = T_W_B @ D. The workpiece is
    # fixed in W. Nominal hole poses in B come from the nominal T_W_B; the camera measures the
    # datum relative to the real base B'. M from (theoretical → measured) then moves the
    # nominal trajectory onto the real holes, expressed in B' (what the controller commands).
    D = _T(np.radians([0.0, 0.3, 0.3]), [0.002, 0.002, 0.002])
    T_W_B = _T([0.0, 0.0, 0.2], [3.0, 0.5, 0.0])
    T_W_P = _T([0.0, 0.0, 0.1], [3.9, 0.6, 0.2])
    datum_P = np.column_stack([DEFAULT_LAYOUT.centres, np.zeros(DEFAULT_LAYOUT.count)])
    theoretical = apply_to_points(np.linalg.inv(T_W_B) @ T_W_P, datum_P)
    measured = apply_to_points(np.linalg.inv(T_W_B @ D) @ T_W_P, datum_P)
    M = fit_rigid(theoretical, measured).M
    assert np.allclose(M, np.linalg.inv(D), atol=1e-12)
    holes_P = np.array([_T([0, 0, 0], [0.1 * k, 0.05, 0.0]) for k in range(4)])
    nominal = np.linalg.inv(T_W_B) @ T_W_P @ holes_P
    compensated = apply_compensation(M, nominal)
    true_in_B_real = np.linalg.inv(T_W_B @ D) @ T_W_P @ holes_P
    assert np.allclose(compensated, true_in_B_real, atol=1e-12)
    assert not np.allclose(nominal, true_in_B_real, atol=1e-4)


def test_input_validation():
    P = np.zeros((4, 3))
    with pytest.raises(InputError, match=r"\(N, 3\)"):
        fit_rigid(np.zeros((4, 2)), np.zeros((4, 2)))
    with pytest.raises(InputError, match=">= 3"):
        fit_rigid(P[:2], P[:2])
    line = np.column_stack([np.linspace(0, 1, 5), np.zeros(5), np.zeros(5)])
    with pytest.raises(InputError, match="collinear"):
        fit_rigid(line, line)
    with pytest.raises(InputError, match="differ in shape"):
        fit_rigid(np.eye(3), np.eye(4)[:, :3])
    with pytest.raises(InputError, match="trajectory"):
        apply_compensation(np.eye(4), np.zeros((3, 3)))


finite = st.floats(-1.0, 1.0, allow_nan=False)


@settings(max_examples=60, deadline=None)
@given(
    rotvec=st.tuples(finite, finite, finite),
    t=st.tuples(finite, finite, finite),
    seed=st.integers(0, 2**32 - 1),
    n=st.integers(3, 12),
)
def test_best_fit_properties(rotvec, t, seed, n):
    rng = np.random.default_rng(seed)
    P = rng.uniform(-0.2, 0.2, (n, 3))
    if np.linalg.svd(P - P.mean(axis=0), compute_uv=False)[1] < 1e-3:
        return  # (nearly) collinear draws are refused by design, tested above
    M_true = _T(np.array(rotvec) * 3.0, t)
    Q = apply_to_points(M_true, P)
    fit = fit_rigid(P, Q)
    # exact recovery, proper rotation
    assert np.allclose(fit.M, M_true, atol=1e-9)
    assert np.linalg.det(fit.M[:3, :3]) == pytest.approx(1.0)
    # with noise: swapping roles inverts M, and residuals sum to zero (centroids coincide)
    Qn = Q + rng.normal(0, 1e-3, Q.shape)
    f, b = fit_rigid(P, Qn), fit_rigid(Qn, P)
    assert np.allclose(f.M @ b.M, np.eye(4), atol=1e-9)
    assert np.allclose(f.residuals.sum(axis=0), 0.0, atol=1e-12)
    # least squares: the fit is no worse than the true transform on noisy data
    true_rss = np.sum((Qn - apply_to_points(M_true, P)) ** 2)
    assert np.sum(f.residuals**2) <= true_rss + 1e-15


def test_metrics():
    actual = np.array([[0.001, -0.002, 0.0005], [0.0, 0.0, 0.0]])
    target = np.zeros((2, 3))
    assert np.allclose(hole_errors_mm(actual, target), [[1.0, 2.0, 0.5], [0, 0, 0]])
    signed, absolute = mean_error_mm(actual, target)
    assert signed == pytest.approx([0.5, -1.0, 0.25]) and absolute == pytest.approx([0.5, 1, 0.25])
    a = np.array([0.0, 0.0, 1.0])
    n = Rotation.from_rotvec([np.radians(0.001), 0, 0]).apply(a)
    # 0.001° resolved to 1e-9 deg, and a flipped normal is the same plate
    assert orientation_error_deg(n, a) == pytest.approx(0.001, abs=1e-9)
    assert orientation_error_deg(-n, a) == pytest.approx(0.001, abs=1e-9)
    assert orientation_error_deg(np.array([[1.0, 0, 0]]), a) == pytest.approx([90.0])
    with pytest.raises(InputError, match="non-zero"):
        orientation_error_deg(np.zeros(3), a)
    dt, dr = pose_error(_T([0, 0, np.radians(0.5)], [0.001, 0, 0]), np.eye(4))
    assert dt == pytest.approx(1.0) and dr == pytest.approx(0.5)
