"""The live camera view with its guidance to the marker, and guidance / auto-align.

The live view renders the ideal camera at the teleop pose, detects the marker and draws the overlay;
when the marker is not (wholly) in view, the nominal model says where it is (an arrow and a
suggested jog). `Guidance.guide_from_model` aims the camera from the nominal model (headless);
`Guidance.auto_align` is the paper's fine adjustment, closed-loop visual servoing from the
MEASURED datum. All of them work on the session's chosen datum (`WorkflowSteps.select_datum`).
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass

import cv2
import numpy as np

from app.session.steps import STEP_TITLES, Preconditions, StepError


def _align_azimuths(datum: int) -> tuple[float, ...]:
    """View-tilt directions (rad, in the marker frame) tried for a datum, in order
    (`app.workflow.DATUM_AZIMUTHS`): each keeps the camera on the side away from the plate's
    other datum, so that one stays out of the picture."""
    from app.workflow import DATUM_AZIMUTHS

    return tuple(DATUM_AZIMUTHS[datum])


ALIGN_TOLERANCE = (0.001, math.radians(0.3))
"""Auto-align is done when the re-planned camera pose is within 1 mm and 0.3° of the current one."""

ALIGN_MAX_MOVES = 5
"""Auto-align gives up (not aligned, residual reported) after this many moves."""


@dataclass(frozen=True)
class LiveView:
    """One frame for the camera panel.

    Attributes:
        image: (H, W, 3) uint8 RGB with the detection overlay and, if needed, a guidance arrow.
        in_view: the whole marker was detected and identified in this frame.
        guidance_md: a sentence for the operator: what is seen, or where the marker is and how far.
    """

    image: np.ndarray
    in_view: bool
    guidance_md: str


class Guidance(Preconditions):
    """The live view, guidance to the marker, model-based guiding and auto-align."""

    def live_view(self) -> LiveView:
        """The camera source's newest frame with the marker detected, the overlay and guidance.

        The simulated camera's live frame is the ideal render at the teleop pose (no sensor noise;
        the capture applies the sensor model); a real camera's is its newest frame
        (`app.station.sources`), posed by the pose source at the frame's time stamp.
        """
        frame = self._camera_source.read()
        state = self.teleop.state()
        key = (frame.index, state.joints, self._station_index, self._deviation, self._calibration_source, self._datum)
        cached = self._live_cache
        if cached is not None and cached[0] == key:
            return cached[1]  # neither the picture nor the robot changed: the same view, no detection
        live = self._render_live(frame)
        self._live_cache = (key, live)
        return live

    def _render_live(self, frame) -> LiveView:
        from app.station.sources import SourceError
        from vision.detect import detect_marker, draw_overlay
        from vision.exceptions import RefusedView
        from vision.pose import solve_pnp

        rgb, cam = frame.image, frame.camera
        try:
            T_B_E = frame.T_B_E if frame.T_B_E is not None else self._pose_source.T_B_E(frame.timestamp)
        except SourceError as exc:  # e.g. a frame beyond the pose log: the picture is still shown
            image = draw_overlay(rgb, None)
            return LiveView(image=image, in_view=False, guidance_md=f"**No robot pose for this frame:** {exc}")
        try:
            det = detect_marker(rgb, cam, expected_px=self._expected_px(T_B_E, cam))
        except RefusedView as refusal:
            self._live_detected = False
            image = draw_overlay(rgb, None, refusal=refusal)
            text = self._guidance(T_B_E, image, cam, reason=f"{refusal.reason}: {refusal.detail}")
            return LiveView(image=image, in_view=False, guidance_md=text)
        T_C_T = None
        try:
            T_C_T = solve_pnp(det.centres_ideal_px, cam).T_C_T
        except Exception:  # a pose is only decoration here; the capture step judges the view
            T_C_T = None
        image = draw_overlay(rgb, det, T_C_T=T_C_T, camera=cam)
        offset = self._other_datum_offset(T_B_E, T_C_T)
        if offset is not None:  # the plate's other marker, which looks alike
            self._live_detected = False
            reason = f"wrong_datum: the marker seen is {offset * 1e3:.0f} mm from {self._datum_label()}, another datum"
            text = self._guidance(T_B_E, image, cam, reason=reason)
            return LiveView(image=image, in_view=False, guidance_md=text)
        self._live_detected = True
        q = det.quality
        text = f"**Marker in view** ({self._datum_label()}): {q.circles_found}/{q.circles_expected} circles"
        if T_C_T is not None:
            dist = float(np.linalg.norm(T_C_T[:3, 3]))
            tilt = math.degrees(math.acos(min(1.0, abs(T_C_T[2, 2]))))
            text += f", {dist * 1e3:.0f} mm away, tilt {tilt:.0f}°"
            if not 20.0 <= tilt <= 40.0:
                text += " — *Auto-align* tilts to the 20–40° measuring pose"
        return LiveView(image=image, in_view=True, guidance_md=text + ". Ready to *Capture marker*.")

    def _other_datum_offset(self, T_B_E: np.ndarray, T_C_T: np.ndarray | None) -> float | None:
        """How far (m) a marker seen at ``T_C_T`` is from the chosen datum's nominal position in B, if
        farther than `app.workflow.DATUM_MATCH_RADIUS` (then it is another datum); None when it is the
        chosen one, or when that cannot be told (no calibration or no pose)."""
        from app.workflow import DATUM_MATCH_RADIUS

        X = self._calibration_X()
        if X is None or T_C_T is None:
            return None
        seen_B = (T_B_E @ X @ T_C_T)[:3, 3]
        offset = float(np.linalg.norm(seen_B - self.T_B_T_nominal()[:3, 3]))
        return offset if offset > DATUM_MATCH_RADIUS else None

    def _expected_px(self, T_B_E: np.ndarray, cam) -> tuple[float, float] | None:
        """Where the nominal model images the chosen datum's origin (ideal pixels), if calibrated and
        ahead: the detector then picks that marker when several are complete in view."""
        X = self._calibration_X()
        if X is None:
            return None
        p_C = np.linalg.inv(T_B_E @ X) @ self.T_B_T_nominal()[:, 3]
        if p_C[2] <= 1e-3:
            return None
        return (float(cam.fx * p_C[0] / p_C[2] + cam.cx), float(cam.fy * p_C[1] / p_C[2] + cam.cy))

    def _guidance(self, T_B_E: np.ndarray, image: np.ndarray, cam, *, reason: str) -> str:
        """Where the chosen datum is from the nominal model, drawn as an arrow on ``image`` (in place).

        With a calibration the camera pose is ``T_B_E @ X``; without one the camera is taken to
        look along the tool axis (the design intent; a few cm off), and the text says so.
        """
        X = self._calibration_X()
        T_B_C = T_B_E @ X if X is not None else T_B_E
        p_B = self.T_B_T_nominal()[:3, 3]
        p_C = np.linalg.inv(T_B_C)[:3, :] @ np.append(p_B, 1.0)
        lateral_B = T_B_C[:3, :3] @ np.array([p_C[0], p_C[1], 0.0])
        h, w = image.shape[:2]
        centre = np.array([w / 2.0, h / 2.0])
        if p_C[2] > 1e-3:
            uv = np.array([cam.fx * p_C[0] / p_C[2] + cam.cx, cam.fy * p_C[1] / p_C[2] + cam.cy])
        else:
            uv = centre + np.array([p_C[0], p_C[1]]) * 1e4
        direction = uv - centre
        inside = 0 <= uv[0] < w and 0 <= uv[1] < h
        if not inside and np.linalg.norm(direction) > 1e-6:
            tip = centre + direction / np.linalg.norm(direction) * (0.42 * min(w, h))
            cv2.arrowedLine(
                image, tuple(int(v) for v in centre), tuple(int(v) for v in tip), (255, 140, 0), 4, cv2.LINE_AA, 0, 0.25
            )
        elif inside:
            cv2.circle(image, (int(uv[0]), int(uv[1])), 18, (255, 140, 0), 2, cv2.LINE_AA)
        moves = [
            f"{'+' if v > 0 else '-'}{name} {abs(v) * 1e3:.0f} mm"
            for name, v in zip(("X", "Y"), lateral_B[:2], strict=True)
            if abs(v) >= 0.005
        ]
        where = "inside the image (partly seen)" if inside else "outside the image (arrow)"
        text = (
            f"**Marker not in view** ({reason}). Model: {self._datum_label()} is {where}, "
            f"{np.hypot(*lateral_B[:2]) * 1e3:.0f} mm "
            f"off the {'optical axis' if X is not None else 'tool axis'}, {p_C[2] * 1e3:.0f} mm ahead."
        )
        if moves:
            text += " Suggested jog: " + ", ".join(moves) + "."
        if X is None:
            text += " (Approximate until hand-eye is calibrated.)"
        return text

    def auto_align(self, *, wait: bool = False) -> str:
        """Closed-loop visual servoing to the measuring pose of the chosen datum (paper's fine adjustment).

        Each iteration measures the datum in a fresh image, plans the camera pose at
        `app.workflow.MEASURING_DISTANCE` and `MEASURING_TILT` from the MEASURED datum
        (`app.station.planning.plan_look_at` with the calibrated X), and sends it to the teleop loop
        as a target, which moves there within the speed caps while the deadman is held. It stops
        when the re-planned pose agrees with the current one (`ALIGN_TOLERANCE`: aligned), on e-stop,
        or after `ALIGN_MAX_MOVES` moves (not aligned; the message gives the residual).

        Preconditions: calibration, e-stop clear, deadman held, marker in view.
        """
        X = self._require_calibration("align")
        self._require_motion("align")
        measured = self._measure_live(X, "align")
        future = self._run_long("Auto-align", lambda: self._servo(X, measured))
        if wait:
            return future.result()
        return "Auto-align started: the robot moves to the measuring pose (E-STOP aborts)."

    def guide_from_model(self, *, wait: bool = True) -> str:
        """Coarse guidance without an operator (headless): aim the camera at the chosen datum where
        the NOMINAL model puts it (`app.workflow.T_B_T_nominal`), at the measuring distance and tilt,
        through the teleop loop (speed caps, deadman). Auto-align then refines from the image.

        Preconditions: calibration (to aim the camera, not the tool), e-stop clear, deadman held.
        """
        from app.station.planning import plan_look_at
        from app.workflow import MEASURING_DISTANCE, MEASURING_TILT
        from robot.errors import UnreachableError

        X = self._require_calibration("guide")
        self._require_motion("guide")
        plan, error = None, None
        for az in _align_azimuths(self._datum):
            try:
                plan = plan_look_at(
                    self.T_B_T_nominal(),
                    MEASURING_DISTANCE,
                    MEASURING_TILT,
                    az,
                    X,
                    C_previous=self.teleop.state().joints.C,
                )
                break
            except UnreachableError as exc:
                error = exc
        if plan is None:
            where = f"the nominal view of {self._datum_label()}"
            raise StepError("guide", "reachable_pose", f"Guide: {where} is out of reach ({error}).")
        self.teleop.set_gizmo_pose(plan.T_B_E)
        if wait and not self.wait_until_still(timeout=30.0):
            s = self.teleop.state()
            why = "; ".join(s.messages[-1:]) or ("still moving" if s.moving else "target pending")
            raise StepError("guide", "robot_still", f"Guide: the robot did not reach the nominal view in 30 s ({why}).")
        self._record("guide", "ok", f"aimed at the nominal datum {self._datum}")
        return f"Camera aimed at {self._datum_label()} from the nominal model."

    def _measure_live(self, X: np.ndarray, step: str):
        from app.workflow import measure_datum
        from vision.exceptions import RefusedView

        capture, _ = self._capture_now(with_truth=False)
        try:
            return measure_datum(
                capture, X, station=self._station_index, datum=self._datum, T_B_T_expected=self.T_B_T_nominal()
            )
        except RefusedView as exc:
            raise StepError(
                step,
                "marker_in_view",
                f"{STEP_TITLES[step]}: the marker of {self._datum_label()} is not usable in view ({exc}). "
                "Guide the camera until the whole marker is seen.",
            ) from None

    def _servo(self, X: np.ndarray, measured) -> str:
        """Re-plan from the latest measurement, move, measure again; at most `ALIGN_MAX_MOVES` moves.

        Aligned only when the camera is within `ALIGN_TOLERANCE` of the pose re-planned from the
        latest measurement (the residual); otherwise it says how far off it stopped."""
        from app.workflow import MEASURING_DISTANCE, MEASURING_TILT

        azimuth = None
        tol_mm, tol_deg = ALIGN_TOLERANCE[0] * 1e3, math.degrees(ALIGN_TOLERANCE[1])
        where = self._datum_label(measured.datum)
        for moves in range(ALIGN_MAX_MOVES + 1):
            plan, azimuth = self._measuring_plan(X, measured, azimuth)
            current = self.teleop.state().T_B_E @ X
            d_mm = float(np.linalg.norm(plan.T_B_C[:3, 3] - current[:3, 3])) * 1e3
            d_deg = math.degrees(math.acos(max(-1.0, min(1.0, float(plan.T_B_C[:3, 2] @ current[:3, 2])))))
            residual = f"residual {d_mm:.2f} mm / {d_deg:.3f}° (tolerance {tol_mm:.0f} mm / {tol_deg:.1f}°)"
            if d_mm < tol_mm and d_deg < tol_deg:
                with self._lock:
                    self._aligned = True
                self._record("align", "ok", f"datum {measured.datum}: {moves} moves, {residual}")
                return (
                    f"Auto-align done after {moves} move(s): camera {MEASURING_DISTANCE * 1e3:.0f} mm from "
                    f"{where}, tilt {math.degrees(MEASURING_TILT):.0f}°, {residual}. Capture marker next."
                )
            if moves == ALIGN_MAX_MOVES:
                break
            self.teleop.set_gizmo_pose(plan.T_B_E)
            self._wait_motion()
            measured = self._measure_live(X, "align")
        with self._lock:
            self._aligned = False
        self._record("align", "not_aligned", f"datum {measured.datum}: {ALIGN_MAX_MOVES} moves, {residual}")
        return (
            f"Auto-align NOT aligned: stopped after {ALIGN_MAX_MOVES} moves with {residual}. "
            "Run Auto-align again, or guide closer and capture (the estimate reports its own quality)."
        )

    def _measuring_plan(self, X: np.ndarray, measured, azimuth: float | None):
        """The camera plan at the measuring distance and tilt from a measured datum, keeping the
        azimuth once one worked (raises `StepError` when none is reachable); (plan, azimuth)."""
        from app.station.planning import plan_look_at
        from app.workflow import MEASURING_DISTANCE, MEASURING_TILT
        from robot.errors import UnreachableError

        C_prev = self.teleop.state().joints.C
        for az in (azimuth,) if azimuth is not None else _align_azimuths(measured.datum):
            try:
                plan = plan_look_at(measured.T_B_T, MEASURING_DISTANCE, MEASURING_TILT, az, X, C_previous=C_prev)
                return plan, az
            except UnreachableError:
                continue
        raise StepError("align", "reachable_pose", "Auto-align: no measuring pose is reachable from here.")

    def _wait_motion(self, step: str = "align", timeout: float = 30.0) -> None:
        """Wait until the teleop loop has reached its target and stopped; ``step`` (a `STEP_TITLES`
        key) names the robot program in the `StepError` raised on e-stop, deadman release or timeout."""
        title = STEP_TITLES[step].removesuffix(" (optional)")
        t_end = time.monotonic() + timeout
        time.sleep(0.05)
        while time.monotonic() < t_end:
            s = self.teleop.state()
            if self._abort.is_set() or s.estopped:
                raise StepError(step, "estop_clear", f"{title} aborted: the e-stop was pressed.")
            if not s.armed:
                raise StepError(step, "deadman", f"{title} paused: the deadman was released.")
            if s.target is None and not s.moving:
                return
            time.sleep(0.02)
        raise StepError(step, "reachable_pose", f"{title}: the robot did not reach its next pose in time.")
