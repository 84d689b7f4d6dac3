"""`trimule compensate --measurement FILE --job FILE --out DIR`: the corrected path for the cell.

M (paper §4.3, eq. 8) is the rigid best fit of the measured datum points onto where the job's
nominal model puts them, both in B: every target point of every datum measured and in the job
(``measured ≈ M @ T_B_P @ T_P_T @ p``); the compensated path is ``M @ nominal path``
(`vision.compensation`). Joint values come from the TriMule's closed-form IK, the wrist kept
continuous. ``DIR`` gets (atomically, `app.dataset.folder.replace_folder`):

* ``path.csv`` / ``path.json``: per pose the label, tool-tip position (mm, B), tool axis (unit, B),
  and the actuated joints rho1, rho2, rho3 (mm), A, C (deg); the JSON adds M and its fit report;
* ``program.nc``: ISO G-code for a 5-axis controller with tool-axis vectors (Fanuc-style tool
  centre point control ``G43.5``: ``X Y Z`` tip, ``I J K`` axis; rapid to approach, feed to drill);
* ``program.src``: KUKA KRL, ``LIN {X, Y, Z, A, B, C}`` in the base (A, B, C = ZYX Euler, deg).
"""

from __future__ import annotations

import csv
import io
import json
import math
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
from scipy.spatial.transform import Rotation

from app.dataset import DatasetError
from app.dataset.folder import replace_folder
from app.pipeline.datum import DatumMeasurement
from app.pipeline.job import Job, load_job, station_job
from app.pipeline.measure import load_measurement
from robot.errors import UnreachableError
from robot.identification.compensate import compensated_joints
from robot.identification.model import IdentificationModel
from robot.kinematics import JointState, TriMule
from vision.compensation import BestFit, fit_datums
from vision.exceptions import InputError
from vision.marker import DEFAULT_LAYOUT, MarkerLayout

FEED_MM_MIN = 100.0
"""Drilling feed in the G-code (mm/min); rapid moves elsewhere."""


def fit_to_job(job: Job, measured_B: Sequence[tuple[int, np.ndarray]], points_T: np.ndarray) -> BestFit:
    """Paper §4.3: M, the rigid best fit of the measured datum points onto the job's nominal ones.

    Args:
        job: the nominal ``T_B_P`` and the datums' ``T_P_T``.
        measured_B: (datum id, measured ``T_B_T`` 4x4 m) per measured datum; ids the job lacks
            are left out.
        points_T: (n, 3) the target points in T (m) that both poses carry: every point of every
            datum enters one least-squares fit (SVD), ``measured ≈ M @ T_B_P @ T_P_T @ p``.

    Raises:
        vision.exceptions.InputError: no measured datum is in the job (names both id sets).
    """
    pts = np.column_stack([points_T, np.ones(len(points_T))])
    pairs = [
        ((job.T_B_P @ job.datums[d] @ pts.T).T[:, :3], (np.asarray(T) @ pts.T).T[:, :3])
        for d, T in measured_B
        if d in job.datums
    ]
    if not pairs:
        raise InputError(
            f"the measurement has datums {sorted(d for d, _ in measured_B)}, "
            f"the job {sorted(job.datums)}: none in common"
        )
    return fit_datums(pairs)


def fit_compensation(measurements: Sequence[DatumMeasurement], layout: MarkerLayout = DEFAULT_LAYOUT) -> BestFit:
    """`fit_to_job` for datums measured at one station, against that station's job (`station_job`),
    on the marker's circle centres (``layout``); the per-point residuals, RMS and max come with it."""
    stations = {m.station for m in measurements}
    if len(stations) != 1:
        raise InputError(f"fit_compensation: datums of one station expected, got stations {sorted(stations)}")
    job = station_job(stations.pop())
    return fit_to_job(job, [(m.datum, m.T_B_T) for m in measurements], np.asarray(layout.points_3d))


def theoretical_trajectory(station: int) -> tuple[list[str], np.ndarray]:
    """The nominal drilling path in B: labels ("h1 approach", ...) and (K, 4, 4) ``T_B_E`` poses."""
    return station_job(station).nominal_path()


def compensated_trajectory(station: int, M: np.ndarray) -> np.ndarray:
    """Paper eq. 8, ξ_ℜk = M · ξ_ℜ'k: the nominal path moved by M, (K, 4, 4) ``T_B_E`` poses."""
    return np.asarray(M) @ theoretical_trajectory(station)[1]


def through_identified_robot(
    path_B: np.ndarray, delta: np.ndarray, model: IdentificationModel | None = None
) -> tuple[np.ndarray, list[JointState]]:
    """The compensated path through an identified robot model (``robot_calibration.json``'s
    parameter errors ``delta``, m and rad, `robot.identification.model.PARAMETERS` order).

    For every pose of ``path_B`` (K, 4, 4, the tool tip and axis wanted in B, e.g. ``M @ nominal``)
    the joint targets that make the IDENTIFIED robot put its tool there
    (`robot.identification.compensate.compensated_joints`, wrist kept continuous), and what a
    Cartesian controller that knows only the nominal model must be sent for them: their nominal
    FK, (K, 4, 4) ``T_B_E`` (its nominal IK gives back the same joints). Raises UnreachableError."""
    model = model or IdentificationModel()
    delta = np.asarray(delta, dtype=float)
    commanded, joints, C = [], [], None
    for T in np.asarray(path_B, dtype=float):
        target = compensated_joints(model, delta, T[:3, 3], T[:3, 2], C_previous=C)
        pose = model.nominal.tool_pose(target.joints)
        # What the controller's own IK makes of the commanded pose must be these joints: the
        # correction holds on this wrist branch only.
        back = model.nominal.inverse(pose[:3, 3], pose[:3, 2], C_previous=C)
        if np.abs(back.actuated - target.joints.actuated).max() > 1e-7:
            raise UnreachableError(
                f"path pose {len(commanded)}: the controller's IK takes the other wrist branch "
                f"(C {back.C:.4f} against {target.joints.C:.4f} rad): the compensation would not hold",
                limit="wrist.branch",
            )
        C = target.joints.C
        joints.append(target.joints)
        commanded.append(pose)
    return np.array(commanded), joints


def identified_station_path(
    station: int,
    T_B_T: Sequence[np.ndarray],
    delta: np.ndarray,
    points_T: np.ndarray = DEFAULT_LAYOUT.points_3d,
    model: IdentificationModel | None = None,
) -> tuple[BestFit, np.ndarray]:
    """A station's compensation through an identified robot: M, the best fit of the datum poses
    identified with the robot (``T_B_T[k]`` is datum k, 4x4 in B, m) onto the station's job
    (`fit_to_job`), then the commanded (K, 4, 4) ``T_B_E`` path of ``M @ nominal`` through the
    identified model (`through_identified_robot`; the nominal robot when ``delta`` is zero).
    What the session's Compensate, the study's identified method and its scoring all run."""
    fit = fit_to_job(station_job(station), list(enumerate(T_B_T)), points_T)
    commanded, _ = through_identified_robot(fit.M @ theoretical_trajectory(station)[1], delta, model)
    return fit, commanded


def joints_along(path_B: np.ndarray, robot: TriMule | None = None) -> list[JointState]:
    """IK of every pose of a path (tip + axis), wrist kept continuous; raises UnreachableError."""
    robot = robot or TriMule()
    joints, C = [], None
    for T in path_B:
        j = robot.inverse(T[:3, 3], T[:3, 2], C_previous=C)
        joints.append(j)
        C = j.C
    return joints


def compensate(measurement: dict[str, Any], job: Job) -> tuple[BestFit, list[str], np.ndarray, np.ndarray]:
    """A measurement file's datums against a job file: M, labels, nominal and compensated
    (K, 4, 4) T_B_E paths (metres)."""
    try:
        fit = fit_to_job(job, sorted(measurement["datums"].items()), measurement["points_T"])
    except InputError as exc:
        raise DatasetError(str(exc)) from None
    labels, nominal = job.nominal_path()
    return fit, labels, nominal, fit.M @ nominal


def _rows(labels: list[str], path: np.ndarray) -> list[dict[str, Any]]:
    rows = []
    for label, T, j in zip(labels, path, joints_along(path), strict=True):
        rows.append(
            {
                "label": label,
                "x_mm": T[0, 3] * 1e3,
                "y_mm": T[1, 3] * 1e3,
                "z_mm": T[2, 3] * 1e3,
                "i": T[0, 2],
                "j": T[1, 2],
                "k": T[2, 2],
                "rho1_mm": j.rho1 * 1e3,
                "rho2_mm": j.rho2 * 1e3,
                "rho3_mm": j.rho3 * 1e3,
                "A_deg": math.degrees(j.A),
                "C_deg": math.degrees(j.C),
                "T_B_E": T.tolist(),
            }
        )
    return rows


def _csv(rows: list[dict[str, Any]]) -> str:
    buf = io.StringIO()
    keys = [k for k in rows[0] if not k.startswith("T_B_E")]
    w = csv.DictWriter(buf, fieldnames=keys, lineterminator="\n")
    w.writeheader()
    for r in rows:
        w.writerow({k: (f"{r[k]:.6f}" if isinstance(r[k], float) else r[k]) for k in keys})
    return buf.getvalue()


def _gcode(rows: list[dict[str, Any]]) -> str:
    out = [
        "%",
        "O1000 (TRIMULE COMPENSATED DRILLING PATH)",
        "(POSITIONS MM IN ROBOT BASE B, I J K = TOOL AXIS UNIT VECTOR)",
        "G21 G90 G94",
        "G43.5 H1 (TOOL CENTRE POINT CONTROL, TOOL-AXIS VECTORS)",
    ]
    for r in rows:
        move = "G01" if r["label"].endswith("drill") else "G00"
        feed = f" F{FEED_MM_MIN:.1f}" if move == "G01" else ""
        out.append(
            f"{move} X{r['x_mm']:.4f} Y{r['y_mm']:.4f} Z{r['z_mm']:.4f} "
            f"I{r['i']:.6f} J{r['j']:.6f} K{r['k']:.6f}{feed} ({r['label'].upper()})"
        )
    out += ["G49", "M30", "%"]
    return "\n".join(out) + "\n"


def _krl(rows: list[dict[str, Any]]) -> str:
    out = ["DEF trimule_drill()", "  ; compensated drilling path, base frame B, mm / deg (A, B, C = ZYX)"]
    for r in rows:
        a, b, c = Rotation.from_matrix(np.asarray(r["T_B_E"])[:3, :3]).as_euler("ZYX", degrees=True)
        out.append(
            f"  LIN {{X {r['x_mm']:.4f}, Y {r['y_mm']:.4f}, Z {r['z_mm']:.4f}, A {a:.5f}, B {b:.5f}, C {c:.5f}}} "
            f"; {r['label']}"
        )
    out.append("END")
    return "\n".join(out) + "\n"


def run_compensate(
    measurement: str | None,
    job: str,
    out: str,
    *,
    overwrite: bool = False,
    robot_calibration: str | None = None,
) -> dict[str, Any]:
    """`trimule compensate`: read the files, fit M, IK along the path, write DIR atomically.

    With ``robot_calibration`` (a ``robot_calibration.json``): M from the datum poses identified
    with the robot (the file's ``T_B_T``), and the joint targets through the identified model
    (`through_identified_robot`); the path files then carry the COMMANDED tool tip and axis (what
    the nominal controller is sent so that the identified robot reaches the job) and, per pose,
    ``T_B_E_target`` (where the identified model puts the tool). A measurement made with the
    nominal robot is refused beside it: its datums already hold the robot's error at the datum
    views, and the identified model would correct that part a second time."""
    from app.dataset.values import opencv_errors_named

    j = load_job(job)
    robot = None
    if robot_calibration is not None:
        from app.pipeline.robot_calibration import load_robot_calibration

        if measurement is not None:
            raise DatasetError(
                f"--measurement {measurement} with --robot-calibration {robot_calibration}: datums measured with the "
                "nominal robot cannot be compensated through the identified one; drop --measurement to use the "
                "datums identified with the robot"
            )
        robot = load_robot_calibration(robot_calibration)
        if not robot.T_B_T:
            raise DatasetError(f"{robot_calibration}: T_B_T: the robot calibration holds no datum poses")
        meas = {"datums": robot.T_B_T, "points_T": np.asarray(DEFAULT_LAYOUT.points_3d)}
        source = f"--robot-calibration {robot_calibration}"
    elif measurement is None:
        raise DatasetError("compensate: give --measurement FILE (or --robot-calibration FILE)")
    else:
        meas = load_measurement(measurement)
        source = f"--measurement {measurement}"
    with opencv_errors_named(f"{source} with --job {job}"):
        fit, labels, nominal, path = compensate(meas, j)
    targets = None
    if robot is not None:
        targets = path
        path, _ = through_identified_robot(targets, robot.delta)
    rows = _rows(labels, path)  # IK of every pose before anything is written
    if targets is not None:
        for row, T in zip(rows, targets, strict=True):
            row["T_B_E_target"] = T.tolist()
    doc = {
        "format": "trimule-path/1",
        "frames": "positions mm and tool axes in the robot base B; T_B_E in metres",
        "measurement": measurement,
        "job": job,
        "M": fit.M.tolist(),
        "fit": fit.report_mm(),
        "poses": rows,
    }
    if robot is not None:
        doc["robot_calibration"] = robot_calibration
        doc["robot_calibration_note"] = (
            "tip, axis and T_B_E are the commanded poses (the nominal controller's IK gives the joints listed); "
            "T_B_E_target is where the identified robot puts the tool"
        )

    def fill(tmp: Path) -> None:
        (tmp / "path.json").write_text(json.dumps(doc, indent=1, allow_nan=False))
        (tmp / "path.csv").write_text(_csv(rows))
        (tmp / "program.nc").write_text(_gcode(rows))
        (tmp / "program.src").write_text(_krl(rows))

    replace_folder(out, fill, overwrite=overwrite, tool="trimule compensate")
    shift = np.linalg.norm((path - nominal)[:, :3, 3], axis=1).max() * 1e3
    print(
        f"compensate: M from {len(meas['datums'])} datum(s), fit RMS {fit.rms * 1e3:.4f} mm; "
        f"{len(rows)} poses moved by up to {shift:.3f} mm"
    )
    if targets is not None:
        correction = np.linalg.norm((path - targets)[:, :3, 3], axis=1).max() * 1e3
        print(f"  through the identified robot ({robot_calibration}): commanded tips up to {correction:.3f} mm off")
    print(f"wrote {out}/path.csv, path.json, program.nc (ISO G-code, G43.5 I J K), program.src (KUKA KRL)")
    return doc
