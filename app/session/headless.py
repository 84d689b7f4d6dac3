"""`trimule serve --headless`: the browser workflow scripted, no browser (same `app.session.Session`).

calibrate or load X → for each datum of the plate (primary, then secondary): guide (from the
nominal model) → auto-align → capture → estimate → add views (fused with the estimate); then
compensate (one M over both datums) → preview, printing each step's message and the per-hole
error table; the scripted operator holds the deadman throughout, so every motion still goes
through the teleop loop's limits.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

from app.session import DEFAULT_CALIBRATION, Session, StepError

HEADLESS_DATUMS = (0, 1)
"""The datums measured before compensating: primary and secondary (`robot.job.T_P_datum`)."""


def run_workflow(
    session: Session,
    *,
    calibrate: bool | None = None,
    views: bool = True,
    out=None,
    calibrate_robot: bool = False,
    tool_presetter: bool = False,
    test_spots: bool = False,
) -> dict:
    """Drive one session through the whole workflow, measuring every datum of `HEADLESS_DATUMS`;
    returns `Session.results`.

    Args:
        session: a fresh session (its scenario decides station and deviation).
        calibrate: True runs the hand-eye routine; False requires a loaded calibration; None
            (default) calibrates only if nothing was loaded at start.
        views: after each datum's estimate, Add views (more views of it, fused with the estimate);
            False measures each datum from its one aligned view, as the paper does.
        out: where the step messages go (default: ``sys.stdout`` at call time, so redirections
            made after import, such as pytest's capture, are honoured).
        calibrate_robot: after the hand-eye calibration, Calibrate robot here (its progress lines
            printed as they come); Compensate then takes the datums identified with the robot,
            so the datum loop is skipped.
        tool_presetter: with ``calibrate_robot``, hold the tool length at the station's tool
            presetter reading (`RobotIdentificationStep.calibrate_robot`).
        test_spots: with ``calibrate_robot``, set the tool tip from test spots (the same step).

    Raises:
        StepError: a step refused (the message names the missing precondition).
    """

    out = out if out is not None else sys.stdout

    from app.ui.plaintext import plain_text

    def say(text: str) -> None:
        print(plain_text(text), file=out, flush=True)  # the UI's markdown, as terminal text

    status = session.status()
    say(f"station S{status.station}, deviation {status.scenario} (hidden); calibration: {status.calibration or 'none'}")
    if calibrate or (calibrate is None and status.calibration is None):
        say(session.calibrate(wait=True))
    if calibrate_robot:
        printed = [""]

        def progress() -> None:  # the step's progress lines, from its worker thread
            line = session.last_message()
            if line != printed[0] and line.startswith("Calibrate robot here:"):
                printed[0] = line
                say(line)

        session.on_change(progress)
        say(session.calibrate_robot(tool_presetter=tool_presetter, test_spots=test_spots, wait=True))
    session.set_deadman(True)
    try:
        for datum in () if calibrate_robot else HEADLESS_DATUMS:
            say(session.select_datum(datum))
            say(session.guide_from_model())
            say(session.auto_align(wait=True))
            say(session.capture())
            say(session.estimate())
            if views:
                say(session.add_views(wait=True))
        say(session.compensate())
    finally:
        session.set_deadman(False)
    say(session.estimate_md().replace("  \n", "\n"))
    say(session.results_md())
    return session.results()


def run_headless(
    scenario: str | None = None,
    *,
    json_path: str | None = None,
    calibration: str | None = None,
    save_dataset: str | None = None,
    calibrate_robot: bool = False,
    tool_presetter: bool = False,
    test_spots: bool = False,
) -> int:
    """Entry point for ``trimule serve --headless [--scenario FILE]``: 0 on success, 2 on a refused step.

    ``save_dataset``: a folder to write the session's own captures to (`Session.captured_observations`,
    as a ``trimule-dataset/1`` folder), for ``calibrate/measure --dataset`` and ``compensate``.
    ``calibrate_robot``: identify the robot at the station first (`run_workflow`), with
    ``tool_presetter`` the tool length at the station's presetter reading, with ``test_spots`` the
    tool tip from test spots."""
    calibration_path = Path(calibration) if calibration else DEFAULT_CALIBRATION
    with Session(scenario=Path(scenario) if scenario else None, calibration_path=calibration_path) as session:
        try:
            results = run_workflow(
                session, calibrate_robot=calibrate_robot, tool_presetter=tool_presetter, test_spots=test_spots
            )
        except StepError as exc:
            print(f"trimule serve --headless: step refused: {exc}", file=sys.stderr)
            return 2
        if json_path:
            from app.system.files import write_text_atomic

            write_text_atomic(json_path, session.results_json() + "\n")
            print(f"wrote {json_path}")
        if save_dataset:
            from app.dataset.writer import save_observations

            status = session.status()
            save_observations(
                save_dataset,
                session.captured_observations(),
                name=f"headless S{status.station}",
                source=f"trimule serve --headless, station {status.station} (simulated; no ground truth here)",
            )
            print(f"wrote {save_dataset}")
        worst = max(max(h["after_mm"]) for h in results["holes"])
        print(json.dumps({"worst_after_mm": worst, "orientation_after_deg": results["orientation_after_deg"]}))
    return 0
