"""Which error source leaves what after robot identification: `calibrate_robot_in_station` with
the robot's geometry (profile ``uncalibrated``: 0.5 mm non-rigid) on, and one other source group
of the profile at a time, then everything at once.

Run: ``python -m app.study.identify_sources [--seed N] [--station K] [--groups a,b]``. Each line
is one rendered identification (40 images); the holes are scored through the true robot under
the drilling load (`app.station.scoring.score_path`).
"""

from __future__ import annotations

import argparse
import time
from dataclasses import replace

from app.station.cell_errors import CellErrors, ErrorLevels, draw_cell_errors
from app.station.identify import calibrate_robot_in_station, uncalibrated_levels
from app.study.cell import BUDGET_GROUPS

GEOMETRY = ("robot_geometric_rms_mm",)


def variants(levels: ErrorLevels) -> list[tuple[str, ErrorLevels]]:
    """(label, levels): geometry alone, geometry + each other group, all of the profile."""
    out = [("geometry only", levels.only_group(GEOMETRY))]
    for name, _, keys in BUDGET_GROUPS:
        if keys == GEOMETRY or name == "depth sensor":  # depth: only the paper's method reads it
            continue
        out.append((f"geometry + {name}", levels.only_group(GEOMETRY + keys)))
    out.append(("all (uncalibrated)", levels))
    out.append(("tool set: geometry only", levels.only_group(GEOMETRY)))
    out.append(("tool set: all (uncalibrated)", levels))
    return out


UNSEEN = ("L_t", "zero.A")
"""The true robot's parameters no camera on the A body can see: the tool length and the A zero
move the tool tip and axis against the camera, which sits on the same body after them."""


def with_tool_set(errors: CellErrors) -> CellErrors:
    """Counterfactual (diagnosis only, never a study profile): the same cell with the true tool
    length and A zero equal to the controller's, as tool setting and the A axis' reference would
    give them; what is left is what the camera could reach."""
    from app.station.true_robot import PARAMETERS, RobotErrors

    if errors.robot is None:
        return errors
    delta = errors.robot.delta.copy()
    for i, (name, _) in enumerate(PARAMETERS):
        if name in UNSEEN:
            delta[i] = 0.0
    return replace(errors, robot=RobotErrors.from_delta(delta))


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(description=__doc__)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--station", type=int, default=0)
    p.add_argument("--groups", default="", help="comma-separated labels to run (default all)")
    p.add_argument("--stiffness-scale", type=float, default=None, help=argparse.SUPPRESS)
    args = p.parse_args(argv)
    levels = uncalibrated_levels()
    if args.stiffness_scale is not None:
        levels = replace(levels, robot_stiffness_N_per_um=levels.robot_stiffness_N_per_um * args.stiffness_scale)
    wanted = [g for g in args.groups.split(",") if g]
    for label, lv in variants(levels):
        if wanted and not any(w in label for w in wanted):
            continue
        t = time.perf_counter()
        errors = draw_cell_errors(lv, args.seed)
        if label.startswith("tool set"):
            errors = with_tool_set(errors)
        run = calibrate_robot_in_station(
            station=args.station, seed=args.seed, levels=lv, errors=errors, progress=lambda s: None
        )
        h, n, a = run.hole_error_mm, run.normality_deg, run.hole_axes_mm
        axes = {m: "/".join(f"{v:.3f}" for v in a[m]) for m in a}
        print(
            f"{label:<50} identified {h['identified']:.4f} mm (x/y/z {axes['identified']}) {n['identified']:.4f} deg"
            f" | without {h['without_identification']:.4f} mm (x/y/z {axes['without_identification']}) "
            f"{n['without_identification']:.4f} deg | {run.document['reprojection_rms_px']:.4f} px | "
            f"{time.perf_counter() - t:.0f} s",
            flush=True,
        )


if __name__ == "__main__":
    main()
