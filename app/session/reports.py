"""Reports: the results (JSON, CSV, a plot image), the UI's text, and the atomic session log (`SessionLog`).

Units at this edge: mm and degrees (the session computes in m and rad); poses as 4x4 lists.
"""

from __future__ import annotations

import csv
import io
import json
import math
import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING, Any

import cv2
import numpy as np

from app.session.errors import STEP_TITLES, STEPS, StepError
from app.session.state import SessionStatus, Site, datums_text

if TYPE_CHECKING:
    from app.pipeline.datum import DatumMeasurement
    from app.session.handeye import HandEye
    from app.session.runner import StepRunner
    from app.session.store import MeasurementStore


class Reports:
    """Results, exports and the workflow / estimate / results / Table V text (reads only).

    Args:
        site: station, deviation and the chosen datum.
        hand_eye: the calibration in force.
        store: what was measured.
        runner: the long step running and the last message.
    """

    def __init__(self, site: Site, hand_eye: HandEye, store: MeasurementStore, runner: StepRunner) -> None:
        self._site = site
        self._hand_eye = hand_eye
        self._store = store
        self._runner = runner

    def results(self) -> dict[str, Any]:
        """Everything measured so far (JSON-ready; mm and degrees at this edge)."""
        site, store, calibration = self._site, self._store, self._hand_eye.result
        out: dict[str, Any] = {
            "scenario": site.scenario.name,
            "station": site.station_index,
            "deviation": {"label": site.deviation_label, **site.deviation.as_dict()},
            "calibration": self._hand_eye.source,
        }
        camera = getattr(calibration, "camera", None)
        if camera is not None:
            out["calibrated_camera"] = {
                "K": _mat(camera.K),
                "dist": list(camera.dist),
                "target_scale": float(getattr(calibration, "target_scale", 1.0)),
                "sigma": _calibration_sigma(calibration),
            }
        capture, detection = store.capture, store.detection
        if capture is not None:
            out["capture"] = {"circles": detection.quality.as_dict(), "T_B_E": _mat(capture.T_B_E)}
        out["datum"] = site.datum
        estimates = store.estimates
        if estimates:
            out["estimates"] = [_estimate_dict(estimates[d]) for d in sorted(estimates)]
        compensation = store.compensation
        if compensation is not None:
            fit, _ = compensation
            out["compensation"] = {"M": _mat(fit.M), "datums": sorted(estimates), **fit.report_mm()}
        preview = store.preview
        if preview is not None:
            out.update(preview["score"].as_dict())
        if store.table_v is not None:
            out["table_v"] = store.table_v
        return out

    def results_json(self) -> str:
        return json.dumps(self.results(), indent=2, default=_json_default)

    def results_csv(self) -> str:
        """Per-hole errors before and after compensation, mm (absolute, per axis of B)."""
        preview = self._store.preview
        if preview is None:
            raise StepError("results", "preview", "No results yet: run Capture, Estimate, Compensate first.")
        buf = io.StringIO()
        w = csv.writer(buf)
        w.writerow(["hole", "before_x_mm", "before_y_mm", "before_z_mm", "after_x_mm", "after_y_mm", "after_z_mm"])
        score = preview["score"]
        for h in score.holes:
            w.writerow([h.hole, *(f"{v:.6f}" for v in h.before_mm), *(f"{v:.6f}" for v in h.after_mm)])
        w.writerow(
            ["orientation_deg", f"{score.orientation_before_deg:.6f}", "", "", f"{score.orientation_after_deg:.6f}"]
        )
        return buf.getvalue()

    def plot_image(self) -> np.ndarray | None:
        """Bar chart of per-hole errors before/after (RGB), or None before the preview."""
        preview = self._store.preview
        if preview is None:
            return None
        return _error_plot(preview["score"])

    def plot_png(self) -> bytes:
        img = self.plot_image()
        if img is None:
            raise StepError("results", "preview", "No plot yet: run Capture, Estimate, Compensate first.")
        ok, buf = cv2.imencode(".png", cv2.cvtColor(img, cv2.COLOR_RGB2BGR))
        return buf.tobytes()

    def fit_text(self) -> str:
        """ "M from 2 datums (0 primary, 1 secondary), 40 points, best-fit residual rms … mm, max … mm"
        for the compensation in force (or "")."""
        compensation = self._store.compensation
        if compensation is None:
            return ""
        fit, _ = compensation
        datums = self._store.compensation_datums
        return (
            f"M from {len(datums)} datum{'s' if len(datums) != 1 else ''} ({datums_text(datums)}), "
            f"{len(fit.distances)} points, best-fit residual rms {fit.rms * 1e3:.4f} mm, max {fit.max * 1e3:.4f} mm"
        )

    def steps_md(self, status: SessionStatus) -> str:
        """The workflow panel's text for ``status`` (the session's `SessionStatus` now)."""
        st = status
        # Labels, not bare ids: "estimated datums: 0" read as a count of none.
        estimated = ", ".join(self._site.datum_label(d) for d in st.estimated_datums) or "none yet"
        lines = [
            f"**Station S{st.station}** · deviation: {st.scenario} (hidden) · calibration: {st.calibration or '—'}",
            f"Working on **{self._site.datum_label(st.datum)}** · estimated: {estimated}",
        ]
        camera_line = _calibrated_camera_text(self._hand_eye.result)
        if camera_line:
            lines.append(camera_line)
        if st.robot_identified_at is not None:
            lines.append(
                f"Robot identified at S{st.robot_identified_at}: "
                + (
                    "Compensate goes through it."
                    if st.robot_identified_at == st.station
                    else "not used here (its datum poses are that station's); Calibrate robot here again."
                )
            )
        for key in STEPS:
            lines.append(f"{'[x]' if st.steps[key] else '[ ]'} {STEP_TITLES[key]}")
        if st.busy:
            lines.append(f"*{st.busy} running…*")
        elif self._runner.last_message:
            lines.append(self._runner.last_message)
        return "  \n".join(lines)

    def scenario_md(self) -> str:
        return (
            f"Station S{self._site.station_index}; deviation in force: **{self._site.deviation_label}** "
            "(applied to the simulated carriage, hidden from the measurement)."
        )

    def estimate_md(self) -> str:
        """Every estimated datum of the station (pose in B, mm; 1σ; quality), then the fit of M."""
        estimates = self._store.estimates
        parts = [_estimate_text(estimates[d], self._site.datum_label(d)) for d in sorted(estimates)]
        if self._store.compensation is not None:
            parts.append(f"**Best fit**: {self.fit_text()}")
        return "  \n".join(parts)

    def results_md(self) -> str:
        preview = self._store.preview
        if preview is None:
            return "No results yet: Capture marker → Estimate pose → Compensate."
        score = preview["score"]
        rows = ["| hole | before x / y / z (mm) | after x / y / z (mm) |", "|---|---|---|"]
        for h in score.holes:
            b = " / ".join(f"{v:.3f}" for v in h.before_mm)
            a = " / ".join(f"{v:.4f}" for v in h.after_mm)
            rows.append(f"| {h.hole} | {b} | {a} |")
        rows.append(f"| orientation | {score.orientation_before_deg:.4f}° | {score.orientation_after_deg:.5f}° |")
        worst = max(max(h.after_mm) for h in score.holes)
        return (
            "**Errors per hole** (absolute, axes of B; "
            "green path = holes, magenta = uncompensated, blue = compensated)\n\n"
            + "\n".join(rows)
            + f"\n\nWorst after compensation: **{worst:.4f} mm**"
        )

    def table_v_md(self) -> str:
        r = self._store.table_v
        if r is None:
            return "Table V: not run yet."
        mine = r.get("mean_error_mm", [float("nan")] * 3)
        rows = [
            "| | x (mm) | y (mm) | z (mm) | orientation (°) |",
            "|---|---|---|---|---|",
            "| this run | "
            + " | ".join(f"{v:.4f}" for v in mine)
            + f" | {r.get('mean_orientation_error_deg', float('nan')):.5f} |",
        ]
        paper = r.get("paper")
        if paper:
            rows.append(
                "| paper | "
                + " | ".join(f"{v:.4f}" for v in paper["mean_error_mm"])
                + f" | {paper['mean_orientation_error_deg']:.5f} |"
            )
        return f"**Table V** ({r.get('views')} views)\n\n" + "\n".join(rows)


class SessionLog:
    """The session's event log: each step's outcome, and (with a path) the JSON file rewritten
    atomically after every event with the results so far (``{"events": [...], "results": {...}}``).

    Args:
        path: the log file (checked writable by the caller), or None to keep the log in memory.
        results: the results to write beside the events (`Reports.results`).
        on_write_error: told a sentence when the file cannot be written (the workflow status).
    """

    def __init__(
        self,
        path: Path | None,
        results: Callable[[], dict[str, Any]],
        on_write_error: Callable[[str], None],
    ) -> None:
        self.path = path
        self._results = results
        self._on_write_error = on_write_error
        self._lock = threading.Lock()
        self._events: list[dict[str, Any]] = []

    @property
    def events(self) -> list[dict[str, Any]]:
        """The events so far ({"t" (s, Unix time), "step", "outcome", "detail"}), a copy."""
        with self._lock:
            return list(self._events)

    def record(self, step: str, outcome: str, detail: str) -> None:
        """Append an event and rewrite the log file atomically (if a path was given)."""
        entry = {"t": time.time(), "step": step, "outcome": outcome, "detail": detail}
        with self._lock:
            self._events.append(entry)
            events = list(self._events)
        path = self.path
        if path is not None:
            from app.system.files import write_text_atomic

            # The path was checked at start; if the disk fails later, the step has already happened,
            # so the operator is told and the log stays in memory (the next write retries it all).
            try:
                write_text_atomic(
                    path, json.dumps({"events": events, "results": self._results()}, default=_json_default, indent=1)
                )
            except OSError as exc:
                self._on_write_error(f"Error: session log {path} not written ({exc.strerror or exc})")


def _estimate_dict(m: DatumMeasurement) -> dict[str, Any]:
    """One datum's estimate for `Reports.results`: pose in B (m), 1σ in camera axes (mm, deg), quality."""
    pose = m.measurement.pose
    return {
        "datum": m.datum,
        "T_B_T": _mat(m.T_B_T),
        "std_translation_mm_C": (pose.std_translation_m * 1e3).tolist(),
        "std_rotation_deg_C": np.degrees(pose.std_rotation_rad).tolist(),
        "reprojection_rms_px": pose.rms_px,
        "tilt_deg": math.degrees(pose.tilt_rad),
        "quality": m.measurement.detection.quality.as_dict(),
        "views": m.views,
        **({"std_fused_B": _fused_std(m.fused_covariance_B)} if m.fused_covariance_B is not None else {}),
    }


def _fused_std(cov_B: np.ndarray) -> dict[str, list[float]]:
    """1σ of a fused pose from its 6x6 (δθ, δt) covariance in B: ``translation_mm``, ``rotation_deg``."""
    sd = np.sqrt(np.clip(np.diag(cov_B), 0.0, None))
    return {"translation_mm": (sd[3:] * 1e3).tolist(), "rotation_deg": np.degrees(sd[:3]).tolist()}


def _estimate_text(m: DatumMeasurement, label: str) -> str:
    """One datum's estimate for the Workflow tab: position (mm) and normal in B, 1σ, quality."""
    pose = m.measurement.pose
    t = m.T_B_T[:3, 3] * 1e3
    n = m.T_B_T[:3, 2]
    std_t = pose.std_translation_m * 1e3
    std_r = np.degrees(pose.std_rotation_rad)
    q = m.measurement.detection.quality
    if m.fused_covariance_B is not None:
        f = _fused_std(m.fused_covariance_B)
        (a, b, c), (u, v, w) = f["translation_mm"], f["rotation_deg"]
        sigma = f"fused over {m.views} views, 1σ (B axes): {a:.4f} / {b:.4f} / {c:.4f} mm, {u:.4f} / {v:.4f} / {w:.4f}°"
    else:
        sigma = (
            f"1σ (camera axes): {std_t[0]:.3f} / {std_t[1]:.3f} / {std_t[2]:.3f} mm, "
            f"{std_r[0]:.4f} / {std_r[1]:.4f} / {std_r[2]:.4f}°"
        )
    return (
        f"**Datum T in B** ({label}): ({t[0]:.3f}, {t[1]:.3f}, {t[2]:.3f}) mm, "
        f"normal ({n[0]:.5f}, {n[1]:.5f}, {n[2]:.5f})  \n"
        f"{sigma}  \n"
        f"Quality{' (first view)' if m.views > 1 else ''}: {q.circles_found}/{q.circles_expected} circles, "
        f"reprojection rms {pose.rms_px:.3f} px, tilt {math.degrees(pose.tilt_rad):.1f}°, "
        f"blur σ {q.blur_sigma_px:.2f} px"
    )


def _mat(T: np.ndarray) -> list[list[float]]:
    return np.asarray(T, dtype=float).round(9).tolist()


def _json_default(o: Any) -> Any:
    if isinstance(o, np.ndarray):
        return o.tolist()
    if isinstance(o, np.generic):
        return o.item()
    raise TypeError(f"not JSON-serialisable: {type(o).__name__}")


def _error_plot(score, width: int = 640, height: int = 300) -> np.ndarray:
    """Two bar panels (before | after), per hole and axis, each on its own mm scale (RGB uint8)."""
    img = np.full((height, width, 3), 255, np.uint8)
    colours = ((220, 60, 50), (60, 160, 60), (50, 90, 220))
    panels = (
        ("before compensation", [h.before_mm for h in score.holes]),
        ("after compensation", [h.after_mm for h in score.holes]),
    )
    pw = width // 2
    for p, (title, values) in enumerate(panels):
        x0, y0, y1 = p * pw + 62, 40, height - 40
        vmax = max(1e-6, *(max(v) for v in values)) * 1.15
        cv2.putText(img, title, (x0, 22), cv2.FONT_HERSHEY_SIMPLEX, 0.5, (0, 0, 0), 1, cv2.LINE_AA)
        cv2.line(img, (x0, y0), (x0, y1), (0, 0, 0), 1)
        cv2.line(img, (x0, y1), (p * pw + pw - 10, y1), (0, 0, 0), 1)
        # The scale label at the tallest bar's height, a tick to it, right-aligned clear of the axis
        # (it used to start left of the axis and run across it).
        label, y_top = f"{vmax / 1.15:.3g} mm", int(y1 - (y1 - y0) / 1.15)
        (tw, th), _ = cv2.getTextSize(label, cv2.FONT_HERSHEY_SIMPLEX, 0.35, 1)
        cv2.line(img, (x0 - 3, y_top), (x0, y_top), (0, 0, 0), 1)
        cv2.putText(
            img, label, (x0 - 6 - tw, y_top + th // 2), cv2.FONT_HERSHEY_SIMPLEX, 0.35, (0, 0, 0), 1, cv2.LINE_AA
        )
        group = (pw - 87) / max(1, len(values))
        for i, v in enumerate(values):
            for a in range(3):
                bx = int(x0 + 8 + i * group + a * (group - 10) / 3)
                bh = int((y1 - y0) * v[a] / vmax)
                cv2.rectangle(img, (bx, y1 - bh), (bx + int((group - 14) / 3), y1), colours[a], -1)
            cv2.putText(
                img,
                f"h{i + 1}",
                (int(x0 + 8 + i * group + group / 3), y1 + 16),
                cv2.FONT_HERSHEY_SIMPLEX,
                0.4,
                (0, 0, 0),
                1,
                cv2.LINE_AA,
            )
    for a, name in enumerate("xyz"):
        cv2.putText(
            img, name, (width - 70 + a * 20, height - 10), cv2.FONT_HERSHEY_SIMPLEX, 0.5, colours[a], 2, cv2.LINE_AA
        )
    return img


def _calibration_sigma(calibration: Any) -> dict[str, Any]:
    """1-σ of a self-calibration: a run's joint result or a loaded file's ``sigma`` ({} if none)."""
    joint = getattr(calibration, "joint", None)
    return dict(joint.sigma if joint is not None else getattr(calibration, "sigma", {}) or {})


def _calibrated_camera_text(calibration: Any) -> str:
    """ "Camera (self-calibrated): fx … ± … px, …" for the workflow panel, or "" (X-only calibration)."""
    camera = getattr(calibration, "camera", None)
    if camera is None:
        return ""
    s = _calibration_sigma(calibration)

    def pm(key: str) -> str:
        return f" ± {s[key]:.2f}" if isinstance(s.get(key), int | float) else ""

    scale = float(getattr(calibration, "target_scale", 1.0))
    return (
        f"Camera (self-calibrated): fx {camera.fx:.2f}{pm('fx')}, fy {camera.fy:.2f}{pm('fy')}, "
        f"cx {camera.cx:.2f}{pm('cx')}, cy {camera.cy:.2f}{pm('cy')} px, k1 {camera.dist[0]:+.4f}, "
        f"k2 {camera.dist[1]:+.4f}; marker scale {scale:.5f}"
    )
