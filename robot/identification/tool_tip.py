"""The tool tip from drilled test spots: the two tool parameters a spindle camera cannot see.

The camera rides on the A body, after the last joint. The tool's length ``L_t`` and the A axis'
zero ``zero.A`` also sit there, so the hand–eye X absorbs them exactly: for any change of the two,
``X' = G · X`` with ``G = T_B_E(delta')⁻¹ · T_B_E(delta)`` (a constant of the chain, see
`robot.identification.model`) leaves every camera pose, every reprojection and the datum poses as
they were. The QR reduction names them ``absorbed by X``. A test spot sees them: the drill's point
enters the plate where the TRUE tool tip is, and the camera reads that point back on the datum's
plane (`vision.spot`): its centre is the tip's position on the face, its rim radius the tip's depth
past the face (`robot.job.spot_depth`).

`fit_tool_tip` estimates the free ones of ``("L_t", "zero.A")`` from the spots by Gauss–Newton
with the rest of the identified model held, then moves X by G. Why these two and not a free
tool-tip offset: a lateral tip offset along y_A is what an A-axis zero error gives (it also tilts
the axis, which positions alone cannot see; a holder's run-out is a few µm, an A reference a few
tenths of a mrad), and the tool's length along its axis is what a tool change gets wrong. The
x_A component has no such cause; it stays in the residuals, which are checked.

Frames: B the robot base, E the tool tip, T the primary datum (z_T into the plate, the face at
z_T = 0). Metres and radians.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from robot.identification.model import IdentificationModel, parameter_index
from robot.kinematics import JointState

TOOL_TIP_PARAMETERS = ("L_t", "zero.A")
"""What test spots estimate: the tool's length and the A axis' zero."""

SPOT_SIGMA_M = 1e-5
"""1-σ of one spot coordinate as measured (centre on the face, depth from the rim), m: the spread of
rendered measurements against the marks drilled (`tests/test_tool_tip.py`), a floor for σ."""

SPOT_RESIDUAL_LIMIT_M = 1e-4
"""Largest residual of a spot after the fit, m (the hole tolerance): beyond it the spot is not explained by the tool's
length and the A zero (a wrong mark, a chip, a bad view) and the fit is refused."""

MAX_CORRECTION = {"L_t": 0.01, "zero.A": math.radians(0.5)}
"""Largest correction taken, m / rad: beyond it the tool is not the one the model describes."""


class ToolTipRefused(ValueError):
    """Test spots that cannot be trusted to set the tool tip; the message names the spot and why."""


@dataclass(frozen=True)
class SpotObservation:
    """One measured test spot.

    Attributes:
        q: (5,) the actuated joints the spot was drilled at (the controller's report), m / rad.
        tip_T: (3,) where the tool tip went, in the primary datum frame T: x, y the spot's centre on
            the face, z its depth past the face (from the rim), m.
        name: for messages (e.g. ``"spot0"``).
        seed: the full joint state (assembly mode), when known.
    """

    q: np.ndarray
    tip_T: np.ndarray
    name: str
    seed: JointState | None = None


@dataclass(frozen=True)
class ToolTipFit:
    """`fit_tool_tip`'s result.

    Attributes:
        delta: (n,) the identified parameter errors with the tool tip's set (m, rad).
        X: the hand–eye ``T_E_C`` moved with them (every camera pose unchanged), 4x4.
        correction: per estimated parameter, what the spots added (m or rad).
        sigma: per estimated parameter, its 1-σ (m or rad).
        residuals_m: (k, 3) spot residuals after the fit (measured − predicted, axes of T), m.
        residuals_before_m: the same before it.
        held_out_m: (k, 3) each spot predicted by the fit on the OTHER spots (leave-one-out), m;
            NaN when the others alone cannot fix every parameter.
    """

    delta: np.ndarray
    X: np.ndarray
    correction: dict[str, float]
    sigma: dict[str, float]
    residuals_m: np.ndarray
    residuals_before_m: np.ndarray
    held_out_m: np.ndarray


def predicted_tips_T(
    model: IdentificationModel, delta: np.ndarray, T_B_T: np.ndarray, spots: Sequence[SpotObservation]
) -> np.ndarray:
    """(k, 3) the tool tip of each spot's joints through ``model`` at ``delta``, in T (m)."""
    T_T_B = np.linalg.inv(T_B_T)
    poses = model.tool_poses(np.array([s.q for s in spots]), delta, seeds=[s.seed for s in spots])
    return np.einsum("ij,kj->ki", T_T_B[:3, :3], poses[:, :3, 3]) + T_T_B[:3, 3]


def fit_tool_tip(
    model: IdentificationModel,
    delta: np.ndarray,
    X: np.ndarray,
    T_B_T: np.ndarray,
    spots: Sequence[SpotObservation],
    *,
    held: Sequence[str] = (),
) -> ToolTipFit:
    """Set ``L_t`` and ``zero.A`` (those not in ``held``) from measured test spots.

    Args:
        delta: (n,) the identified parameter errors (from the camera views), m / rad.
        X: the identified hand–eye ``T_E_C`` (4x4, m).
        T_B_T: the identified primary datum pose in B (4x4, m), the frame the spots are read in.
        spots: at least one measured spot (three coordinates each).
        held: parameters of `TOOL_TIP_PARAMETERS` known otherwise (a presetter's ``L_t``).

    Raises:
        ToolTipRefused: no spot, no free parameter, a correction beyond `MAX_CORRECTION`, or a
            residual beyond `SPOT_RESIDUAL_LIMIT_M` (named by the spot).
    """
    if not spots:
        raise ToolTipRefused("no test spot was measured")
    unknown = [h for h in held if h not in TOOL_TIP_PARAMETERS]
    if unknown:
        raise ToolTipRefused(f"held {unknown[0]!r}: only {TOOL_TIP_PARAMETERS} are set by spots")
    free = [p for p in TOOL_TIP_PARAMETERS if p not in held]
    if not free:
        raise ToolTipRefused("every tool-tip parameter is held: nothing for the spots to set")
    columns = [parameter_index(p) for p in free]
    measured = np.array([np.asarray(s.tip_T, dtype=float) for s in spots])
    if measured.shape != (len(spots), 3) or not np.all(np.isfinite(measured)):
        raise ToolTipRefused(f"spot tips: expected finite (x, y, depth) each, got shape {measured.shape}")
    base = np.asarray(delta, dtype=float).copy()
    before = measured - predicted_tips_T(model, base, T_B_T, spots)
    current, rows = _gauss_newton(model, base, T_B_T, spots, columns)
    after = measured - predicted_tips_T(model, current, T_B_T, spots)
    held_out = np.full_like(after, np.nan)
    for k in range(len(spots)):
        others = [s for j, s in enumerate(spots) if j != k]
        if 3 * len(others) >= len(columns):
            fitted, _ = _gauss_newton(model, base, T_B_T, others, columns)
            held_out[k] = measured[k] - predicted_tips_T(model, fitted, T_B_T, [spots[k]])[0]
    correction = {p: float(current[c] - base[c]) for p, c in zip(free, columns, strict=True)}
    for p, value in correction.items():
        if abs(value) > MAX_CORRECTION[p]:
            unit, scale = ("mm", 1e3) if p == "L_t" else ("mrad", 1e3)
            raise ToolTipRefused(
                f"the spots ask {p} to change by {value * scale:.3f} {unit}, more than "
                f"{MAX_CORRECTION[p] * scale:.1f} {unit}: not this tool or not this spot"
            )
    worst = np.abs(after).max(axis=1)
    for spot, value in zip(spots, worst, strict=True):
        if value > SPOT_RESIDUAL_LIMIT_M:
            raise ToolTipRefused(
                f"{spot.name}: {value * 1e3:.3f} mm off the fitted tool tip "
                f"(limit {SPOT_RESIDUAL_LIMIT_M * 1e3:.3f} mm): "
                "the tool's length and the A zero do not explain it"
            )
    dof = after.size - len(free)
    rms = float(np.sqrt(np.sum(after**2) / dof)) if dof > 0 else 0.0
    sigma_meas = max(rms, SPOT_SIGMA_M)
    cov = np.linalg.pinv(rows.T @ rows) * sigma_meas**2
    sigma = {p: float(math.sqrt(max(cov[i, i], 0.0))) for i, p in enumerate(free)}
    # X absorbs the two exactly: move it so every camera pose stays where the views put it.
    q0, seed0 = spots[0].q, spots[0].seed
    G = np.linalg.inv(model.tool_pose(q0, current, seed=seed0)) @ model.tool_pose(q0, base, seed=seed0)
    return ToolTipFit(
        delta=current,
        X=G @ np.asarray(X, dtype=float),
        correction=correction,
        sigma=sigma,
        residuals_m=after,
        residuals_before_m=before,
        held_out_m=held_out,
    )


def _gauss_newton(
    model: IdentificationModel,
    delta: np.ndarray,
    T_B_T: np.ndarray,
    spots: Sequence[SpotObservation],
    columns: Sequence[int],
) -> tuple[np.ndarray, np.ndarray]:
    """``delta`` with its ``columns`` fitted to the spots' tips (least squares, m), and the last
    (3k, c) Jacobian of the tips in T (m per unit of each parameter)."""
    measured = np.array([np.asarray(s.tip_T, dtype=float) for s in spots])
    current = np.asarray(delta, dtype=float).copy()
    R_T_B = np.linalg.inv(T_B_T)[:3, :3]
    rows = np.zeros((3 * len(spots), len(columns)))
    for _ in range(5):
        poses, J = model.pose_jacobians(
            np.array([s.q for s in spots]), current, seeds=[s.seed for s in spots], columns=list(columns)
        )
        # Tip velocity in B per unit of each parameter: the body twist's v rotated by R_B_E.
        rows = np.concatenate([R_T_B @ poses[k, :3, :3] @ J[k, :3] for k in range(len(spots))])
        residual = (measured - predicted_tips_T(model, current, T_B_T, spots)).ravel()
        step, *_ = np.linalg.lstsq(rows, residual, rcond=None)
        current[list(columns)] += step
        if np.max(np.abs(step)) < 1e-10:
            break
    return current, rows
