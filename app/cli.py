"""The `trimule` command (DESIGN.md "Contracts"): serve, experiments, bench, calibrate, render, marker.

User mistakes (a bad scenario key, an unreadable file, an unreachable pose) end with one line on
stderr naming the problem and exit status 2, never a traceback.
"""

from __future__ import annotations

import argparse
import math
import os
import signal
import sys
import threading
from collections.abc import Sequence
from pathlib import Path

RENDERING_COMMANDS = frozenset({"serve", "experiments", "bench", "calibrate", "render"})
"""Commands that render with MuJoCo: the OpenGL backend is chosen (`app.system.gl`) before they start."""

SEED_MAX = 2**63 - 1
"""Largest seed (numpy's generators take any non-negative int; the scenario file allows this range)."""


def _user_error_types() -> tuple[type[BaseException], ...]:
    """Base classes of the errors that mean "the input was wrong", from whichever packages exist."""
    from robot.errors import RobotError

    types: list[type[BaseException]] = [RobotError, OSError]  # OSError: unreadable or unwritable paths
    for module, name in (
        ("vision.exceptions", "VisionError"),
        ("app.station.errors", "StationError"),
        ("app.session", "StepError"),
        ("app.system.gl", "GLBackendError"),
        ("app.dataset.errors", "DatasetError"),
    ):
        try:
            mod = __import__(module, fromlist=[name])
            types.append(getattr(mod, name))
        except (ImportError, AttributeError):
            pass
    return tuple(types)


def _port(text: str) -> int:
    try:
        port = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected an integer port, got {text!r}") from None
    if not 0 <= port <= 65535:
        raise argparse.ArgumentTypeError(f"port must be 0..65535 (0 picks a free one), got {port}")
    return port


MARKER_LENGTH_MAX_MM = 1000.0
"""Largest grid unit, radius or square of ``trimule marker`` (mm): a printable target's scale."""


def marker_length_arg(text: str) -> float:
    """argparse type of ``marker``'s lengths: finite mm in (0, `MARKER_LENGTH_MAX_MM`] (1e308
    wrote an SVG of overflowed coordinates)."""
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a length in mm, got {text[:40]!r}") from None
    if not (math.isfinite(value) and 0.0 < value <= MARKER_LENGTH_MAX_MM):
        raise argparse.ArgumentTypeError(f"expected a length in (0, {MARKER_LENGTH_MAX_MM:g}] mm, got {text[:40]}")
    return value


def seed_arg(text: str) -> int:
    """argparse type of every ``--seed``: an integer 0..`SEED_MAX` (numpy refuses negatives)."""
    try:
        seed = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a non-negative integer seed, got {text[:40]!r}") from None
    if not 0 <= seed <= SEED_MAX:
        raise argparse.ArgumentTypeError(f"seed must be 0..2**63-1, got {text[:40]}")
    return seed


class _OneLineParser(argparse.ArgumentParser):
    """Usage mistakes end with ONE line on stderr (and exit status 2), like the other user errors."""

    def error(self, message: str) -> None:  # type: ignore[override]
        # The message may quote a non-UTF-8 argument (a surrogate): printed escaped, on one line.
        self.exit(2, f"{self.prog}: error: {_one_line(message)} (see {self.prog} --help)\n")


def _parser() -> argparse.ArgumentParser:
    p = _OneLineParser(prog="trimule", description=__doc__.splitlines()[0])
    sub = p.add_subparsers(dest="command", required=True)

    s = sub.add_parser("serve", help="the browser app (default http://127.0.0.1:8080)")
    s.add_argument("--host", default="127.0.0.1", help="bind address; anything but loopback requires a token")
    s.add_argument("--port", type=_port, default=8080)
    s.add_argument("--scenario", help="scenario TOML to start with (default: the embedded scene)")
    s.add_argument("--calibration", help="hand–eye calibration file to load (default: ./calibration.json)")
    s.add_argument("--log", help="session log to keep (JSON, rewritten atomically after every step)")
    s.add_argument(
        "--headless",
        action="store_true",
        help="run guide → align → capture → estimate → add views → compensate, print it",
    )
    s.add_argument("--json", dest="json_path", help="with --headless: write the session's results (JSON) here")
    s.add_argument(
        "--save-dataset",
        dest="save_dataset",
        help="with --headless: write the session's own captures (calibration and datum views) as a dataset folder",
    )
    s.add_argument(
        "--calibrate-robot",
        action="store_true",
        help="with --headless: Calibrate robot here first (robot_calibration.json beside --calibration); Compensate "
        "then goes through the identified robot",
    )
    s.add_argument(
        "--tool-presetter",
        action="store_true",
        help="with --headless --calibrate-robot: hold the tool length at the station's tool presetter reading",
    )
    s.add_argument(
        "--test-spots",
        action="store_true",
        help="with --headless --calibrate-robot: peck two test spots and set the tool length and the A axis' "
        "zero from them",
    )
    s.add_argument("--camera", metavar="SOURCE", help="a real camera: device index, URL, video file or image folder")
    s.add_argument("--camera-model", metavar="FILE", help="its intrinsics: JSON with K, dist, width, height")
    s.add_argument("--camera-fovy", type=float, metavar="DEG", help="or a nominal pinhole of this vertical FOV")
    s.add_argument("--poses", metavar="FILE", help="robot poses for the camera's frames (JSONL pose log)")

    e = sub.add_parser("experiments", help="the paper's Tables II–V, headless, beside the published values")
    e.add_argument("--scenario", action="append", default=[], help="a scenario TOML (repeatable)")
    e.add_argument("--json", dest="json_path", help="write the results as JSON here")
    e.add_argument("--seed", type=seed_arg, default=0, help="seed for noise and random choices")
    e.add_argument("--quick", action="store_true", help="reduced run (fewer views) for smoke tests")
    from app.study.cli import add_study_arguments

    add_study_arguments(e)

    b = sub.add_parser("bench", help="performance figures, each beside its baseline")
    b.add_argument("--json", dest="json_path")
    b.add_argument("--quick", action="store_true")

    c = sub.add_parser("calibrate", help="hand–eye calibration in the simulated station, or from --dataset DIR")
    c.add_argument("--out", default="calibration.json", help="calibration file to write (atomically)")
    c.add_argument("--seed", type=seed_arg, default=None, help="view plan and noise seed (default 0)")
    c.add_argument("--dataset", help="calibrate from a dataset folder (trimule-dataset/1) instead of the station")
    c.add_argument("--allow-outside-images", action="store_true", help="with --dataset: read images outside its folder")
    c.add_argument(
        "--scenario", help="calibrate the camera of this scenario ([camera], [errors]; its seed unless --seed)"
    )
    c.add_argument(
        "--robot",
        action="store_true",
        help="identify the robot's geometry in the simulated station (default --out robot_calibration.json)",
    )
    c.add_argument(
        "--calibration",
        help="with --robot --dataset: the hand–eye calibration file to start from (X; K/dist when it has them)",
    )
    c.add_argument("--station", type=int, default=0, help="with --robot: the station to identify at (or the dataset's)")
    c.add_argument(
        "--held-out-station", type=int, default=None, help="with --robot: also use the parameters at this station"
    )
    c.add_argument("--views", type=int, default=40, help="with --robot: identification images, 12..40 (default 40)")
    c.add_argument(
        "--robot-accuracy-mm",
        type=float,
        default=0.5,
        help="with --robot: the robot's RMS accuracy before identification (datasheet or last calibration "
        "certificate), the fit's prior; default 0.5 (an uncalibrated robot), about 0.05 for a calibrated one",
    )
    c.add_argument(
        "--tool-length-error-mm",
        type=float,
        default=None,
        help="with --robot --dataset: a tool presetter's reading, the tool's length minus the controller's (mm); "
        "held in the identified model (no camera on the spindle can see it)",
    )
    c.add_argument(
        "--tool-presetter",
        action="store_true",
        help="with --robot in the simulated station: read its tool presetter and hold the tool length at "
        "that reading (a real cell's reading goes in --tool-length-error-mm with --dataset)",
    )
    c.add_argument(
        "--test-spots",
        action="store_true",
        help="with --robot in the simulated station: after the tour, peck two test spots into the plate's margin "
        "and set the tool length and the A axis' zero from where they went (the camera cannot see either)",
    )
    c.add_argument(
        "--intrinsics-only",
        action="store_true",
        help="with --dataset: K and dist from the board photos (cv2.calibrateCamera), no hand–eye X",
    )

    ms = sub.add_parser("measure", help="target poses per view of a dataset and, with a calibration, the datum in B")
    ms.add_argument("--dataset", required=True, help="dataset folder (trimule-dataset/1)")
    ms.add_argument("--calibration", help="calibration file (X, and K/dist when it has them)")
    ms.add_argument("--json", dest="json_path", required=True, help="measurement file to write (atomically)")
    ms.add_argument(
        "--allow-outside-images", action="store_true", help="read images that resolve outside the dataset folder"
    )

    cp = sub.add_parser("compensate", help="the compensated drilling path: CSV/JSON, G-code and KRL")
    cp.add_argument(
        "--measurement", help="a `trimule measure --calibration` file (required without --robot-calibration)"
    )
    cp.add_argument(
        "--robot-calibration",
        help="a `trimule calibrate --robot` file: M from its identified datums, joints through the identified robot",
    )
    cp.add_argument("--job", required=True, help="job file (trimule-job/1; `trimule job` writes today's)")
    cp.add_argument("--out", required=True, help="output directory (must not exist or be empty)")
    cp.add_argument("--overwrite", action="store_true", help="replace an --out directory compensate wrote")

    jb = sub.add_parser("job", help="write a station's drilling job (holes in P) as a job file")
    jb.add_argument("--station", type=int, default=0)
    jb.add_argument("--out", required=True, help="job file to write (JSON)")

    r = sub.add_parser("render", help="export views (RGB, depth, intrinsics, ground truth) for external tools")
    r.add_argument("--scenario", required=True)
    r.add_argument("--out", required=True, help="output directory (must not exist or be empty)")
    r.add_argument("--overwrite", action="store_true", help="replace a non-empty --out directory")

    m = sub.add_parser("marker", help="a printable target at true scale (default: our datum marker)")
    m.add_argument("--out", required=True, help="SVG file to write")
    m.add_argument("--kind", default="trimule", choices=("trimule", "acircles", "circles", "chessboard", "charuco"))
    m.add_argument("--cols", type=int, help="circles per row / inner corners / ChArUco squares along x")
    m.add_argument("--rows", type=int, help="rows of circles / inner corners / ChArUco squares along y")
    m.add_argument("--spacing", type=marker_length_arg, help="grid unit in mm (circle grids, chessboard square)")
    m.add_argument("--radius", type=marker_length_arg, help="circle radius in mm (circle grids)")
    m.add_argument("--polarity", choices=("dark-on-light", "light-on-dark"), help="circle grids")
    m.add_argument("--square", type=marker_length_arg, help="ChArUco square side in mm")
    m.add_argument("--marker", type=marker_length_arg, help="ChArUco marker side in mm")
    m.add_argument("--dictionary", help="ChArUco cv2.aruco dictionary, e.g. DICT_5X5_100")

    from app.input.listing import seconds_arg

    d = sub.add_parser("devices", help="SpaceMouse: what is plugged in, interface and backend chosen, live axes")
    d.add_argument("--seconds", type=seconds_arg, default=5.0, help="how long to show live axes (Ctrl-C ends early)")
    d.add_argument("--once", action="store_true", help="one reading, then exit")
    return p


def _refuse_undecodable_arguments(args: argparse.Namespace) -> None:
    """A file name that is not UTF-8 (bytes the shell passed through as surrogates), or holds a NUL,
    is refused before any work: it could be written but never printed, named in a file, or shown."""
    for name, value in vars(args).items():
        values = value if isinstance(value, list) else [value]
        for v in values:
            if isinstance(v, str):
                if "\x00" in v:  # no file name holds one (only an in-process caller can pass it)
                    shown = _one_line(v.replace("\x00", "\\0"))[:80]
                    raise OSError(f"{_flag(name)} {shown}: a NUL character")
                try:
                    v.encode("utf-8")
                except UnicodeEncodeError:
                    shown = v.encode("utf-8", "backslashreplace").decode("ascii", "replace")[:80]
                    flag = "--" + name.removesuffix("_path").replace("_", "-")
                    raise OSError(f"{flag} {shown}: the name is not valid UTF-8; rename it") from None


def _one_line(text: str) -> str:
    """``text`` as one printable line (no newline, no unencodable surrogate)."""
    return " ".join(text.split()).encode("utf-8", "backslashreplace").decode("utf-8")


FILE_OUTPUTS = {
    "serve": ("log", "json_path"),
    "experiments": ("json_path",),
    "bench": ("json_path",),
    "calibrate": ("out",),
    "measure": ("json_path",),
    "job": ("out",),
    "marker": ("out",),
}
"""Per command, the options naming a file it writes (atomically)."""

FOLDER_OUTPUTS = {"compensate": ("out",), "render": ("out",), "serve": ("save_dataset",)}
"""Per command, the options naming a folder it writes (`app.dataset.folder.replace_folder`)."""

INPUTS = (
    "scenario",
    "calibration",
    "dataset",
    "measurement",
    "robot_calibration",
    "job",
    "camera_model",
    "poses",
    "camera",
    "profile",
)
"""Options that name files or folders a command reads (when they exist as paths)."""


def _flag(dest: str) -> str:
    return "--" + dest.removesuffix("_path").replace("_", "-")


def _check_outputs(args: argparse.Namespace) -> None:
    """Every output checked before any work (refused now, not after minutes of it): its folder
    can be written, and it is none of the inputs, nor inside an input folder (a dataset)."""
    from app.system.files import check_writable_file, check_writable_folder, refuse_input_as_output

    inputs: list[tuple[str, str]] = []
    for dest in INPUTS:
        value = getattr(args, dest, None)
        for v in value if isinstance(value, list) else [value]:
            if isinstance(v, str) and v and os.path.exists(v):
                inputs.append((_flag(dest), v))
    if args.command == "serve" and not getattr(args, "calibration", None):
        from app.session import DEFAULT_CALIBRATION  # loaded when it exists: an input too

        if DEFAULT_CALIBRATION.exists():
            inputs.append(("calibration", str(DEFAULT_CALIBRATION)))
    for dest in FILE_OUTPUTS.get(args.command, ()):
        value = getattr(args, dest, None)
        if value:
            check_writable_file(value, _flag(dest))
            refuse_input_as_output(value, _flag(dest), inputs)
    for dest in FOLDER_OUTPUTS.get(args.command, ()):
        value = getattr(args, dest, None)
        if value:
            check_writable_folder(value, _flag(dest))
            refuse_input_as_output(value, _flag(dest), inputs)
            folder = Path(value)
            if not getattr(args, "overwrite", False) and folder.is_dir() and any(folder.iterdir()):
                hint = " (--overwrite replaces one this command wrote)" if hasattr(args, "overwrite") else ""
                raise OSError(f"{_flag(dest)} {folder}: the folder is not empty; name a new one{hint}")


def _dispatch(args: argparse.Namespace) -> int:
    _refuse_undecodable_arguments(args)
    _check_outputs(args)
    if args.command in RENDERING_COMMANDS:
        from app.system.gl import ensure_gl_backend

        ensure_gl_backend()
    if args.command == "serve":
        _check_serve_options(args)
        sources = _camera_sources(args)
        if args.json_path and not args.headless:
            raise OSError("--json is for --headless (the browser app has Download JSON)")
        if args.save_dataset and not args.headless:
            raise OSError("--save-dataset is for --headless")
        if args.calibrate_robot and not args.headless:
            raise OSError("--calibrate-robot is for --headless (the browser app has its Calibrate robot here button)")
        if args.tool_presetter and not args.calibrate_robot:
            raise OSError("--tool-presetter is for --headless --calibrate-robot (the browser app has its checkbox)")
        if args.test_spots and not args.calibrate_robot:
            raise OSError("--test-spots is for --headless --calibrate-robot (the browser app has its checkbox)")
        if args.headless:
            from app.session.headless import run_headless

            return run_headless(
                args.scenario,
                calibration=args.calibration,
                json_path=args.json_path,
                save_dataset=args.save_dataset,
                calibrate_robot=args.calibrate_robot,
                tool_presetter=args.tool_presetter,
                test_spots=args.test_spots,
            )
        from app.study.paper_tables import table_v_study
        from app.ui.server import serve

        serve(
            table_v_study=table_v_study,
            host=args.host,
            port=args.port,
            scenario=args.scenario,
            log=args.log,
            calibration=args.calibration,
            **sources,
        )
        return 0
    if args.command == "experiments" and args.profile is not None:
        from app.study.cli import run_from_args

        return run_from_args(args)
    if args.command == "experiments":
        from app.study.cli import refuse_study_flags

        refuse_study_flags(args)
        from app.study.paper_tables import run_experiments

        run_experiments(scenarios=args.scenario, json_path=args.json_path, seed=args.seed, quick=args.quick)
        return 0
    if args.command == "bench":
        from app.bench.run import run_bench

        run_bench(quick=args.quick, json_path=args.json_path)
        return 0
    if args.command == "calibrate" and args.tool_length_error_mm is not None and not (args.robot and args.dataset):
        raise OSError(
            "--tool-length-error-mm is for --robot --dataset (a presetter reading held in the identified model)"
        )
    if args.command == "calibrate" and args.tool_presetter and (not args.robot or args.dataset):
        raise OSError(
            "--tool-presetter reads the simulated station's presetter: it is for --robot without --dataset "
            "(with --dataset, give the reading as --tool-length-error-mm)"
        )
    if args.command == "calibrate" and args.test_spots and (not args.robot or args.dataset):
        raise OSError("--test-spots drills in the simulated station: it is for --robot without --dataset")
    if args.command == "calibrate" and args.calibration and not (args.robot and args.dataset):
        raise OSError("--calibration is for --robot --dataset (the hand–eye calibration to identify from)")
    if args.command == "calibrate" and args.robot and args.dataset:
        from app.dataset.errors import DatasetError
        from app.pipeline.robot_identification import run_calibrate_robot_dataset

        if not args.calibration:
            raise DatasetError("--robot --dataset: give --calibration FILE (the hand–eye calibration to start from)")
        if args.scenario or args.seed is not None or args.held_out_station is not None:
            raise DatasetError("--robot --dataset: drop --scenario, --seed and --held-out-station (simulator only)")
        run_calibrate_robot_dataset(
            args.dataset,
            args.calibration,
            "robot_calibration.json" if args.out == "calibration.json" else args.out,
            station=args.station,
            robot_accuracy_mm=args.robot_accuracy_mm,
            tool_length_error_mm=args.tool_length_error_mm,
            allow_outside_images=args.allow_outside_images,
        )
        return 0
    if args.command == "calibrate" and args.robot:
        from app.station.identify import run_calibrate_robot

        scenario = None
        if args.scenario:
            from app.station import load_scenario

            scenario = load_scenario(args.scenario)
        out = "robot_calibration.json" if args.out == "calibration.json" else args.out
        seed = args.seed if args.seed is not None else (scenario.seed if scenario is not None else 0)
        run_calibrate_robot(
            out,
            seed=seed,
            station=args.station,
            scenario=scenario,
            held_out_station=args.held_out_station,
            views=args.views,
            robot_accuracy_mm=args.robot_accuracy_mm,
            tool_presetter=args.tool_presetter,
            test_spots=args.test_spots,
        )
        return 0
    if args.command == "calibrate" and args.dataset:
        from app.pipeline.calibrate import run_calibrate_dataset

        if args.scenario or args.seed is not None:
            from app.dataset.errors import DatasetError

            raise DatasetError("--dataset brings its own camera and poses: drop --scenario and --seed")

        run_calibrate_dataset(
            args.dataset, args.out, allow_outside_images=args.allow_outside_images, intrinsics_only=args.intrinsics_only
        )
        return 0
    if args.command == "measure":
        from app.pipeline.measure import run_measure_dataset

        run_measure_dataset(
            args.dataset, args.json_path, args.calibration, allow_outside_images=args.allow_outside_images
        )
        return 0
    if args.command == "compensate":
        from app.pipeline.compensate import run_compensate

        run_compensate(
            args.measurement, args.job, args.out, overwrite=args.overwrite, robot_calibration=args.robot_calibration
        )
        return 0
    if args.command == "job":
        from app.pipeline.job import write_job

        write_job(args.station, args.out)
        return 0
    if args.command == "calibrate":
        if args.intrinsics_only:
            from app.dataset.errors import DatasetError

            raise DatasetError("--intrinsics-only calibrates a dataset's board photos: give --dataset DIR")
        from app.station import load_scenario
        from app.station.calibration import run_calibration

        scenario = load_scenario(args.scenario) if args.scenario else None
        seed = args.seed if args.seed is not None else (scenario.seed if scenario is not None else 0)
        run_calibration(out=args.out, seed=seed, scenario=scenario)
        return 0
    if args.command == "render":
        from app.station import render_scenario

        render_scenario(args.scenario, args.out, overwrite=args.overwrite)
        return 0
    if args.command == "marker":
        from app.system.files import write_text_atomic
        from vision.targets.boards import board_svg
        from vision.targets.spec import spec_from_options

        keys = ("cols", "rows", "spacing", "radius", "polarity", "square", "marker", "dictionary")
        spec = spec_from_options(args.kind, {k: getattr(args, k) for k in keys})
        write_text_atomic(args.out, board_svg(spec))
        print(f"wrote {args.out} (print at 100 % scale)")
        return 0
    if args.command == "devices":
        from app.input.listing import run_devices

        return run_devices(seconds=args.seconds, once=args.once)
    raise AssertionError(args.command)


def _check_serve_options(args: argparse.Namespace) -> None:
    """What ``serve`` is told to use, checked before a session starts (one line, exit 2).

    An explicit ``--calibration`` that cannot be used ends the command, in every mode: the browser
    app would otherwise start without it, ``--headless`` calibrate itself and exit 0, and ``--camera``
    wait for frames. The default ``./calibration.json`` stays optional (the session reports it)."""
    if args.calibration:
        if not os.path.isfile(args.calibration):
            raise FileNotFoundError(f"--calibration {args.calibration}: no such file (trimule calibrate writes one)")
        from app.dataset.calibration_file import load_calibration_checked
        from app.dataset.errors import DatasetError

        try:
            load_calibration_checked(args.calibration)
        except DatasetError as exc:
            raise DatasetError(f"--calibration {exc}") from None
    if not args.headless:
        from app.ui.network import check_bind

        check_bind(args.host, args.port)


def _camera_sources(args: argparse.Namespace) -> dict[str, object]:
    """``serve --camera``: the camera and pose sources for the session (`app.sources.serve_camera`)."""
    from app.sources.base import SourceError

    if args.camera is None:
        for flag in ("camera_model", "camera_fovy", "poses"):
            if getattr(args, flag) is not None:
                raise SourceError(f"--{flag.replace('_', '-')} needs --camera SOURCE")
        return {}
    if args.headless:
        raise SourceError("--camera is for the browser app; --headless runs the simulated station")
    from app.sources.serve_camera import open_sources

    camera, pose, line = open_sources(
        args.camera,
        camera_model=args.camera_model,
        fovy_deg=args.camera_fovy,
        poses=args.poses,
        calibration=args.calibration,
    )
    print(line, flush=True)
    return {"camera_source": camera, "pose_source": pose}


class Terminated(KeyboardInterrupt):
    """SIGTERM, raised in the main thread like Ctrl-C, so every ``finally`` and cleanup runs (an
    interrupted `render` removes its temporary folder) instead of the process dying mid-write."""


def _raise_terminated(signum: int, frame: object) -> None:
    raise Terminated


def main(argv: Sequence[str] | None = None) -> int:
    args = _parser().parse_args(argv)
    if threading.current_thread() is threading.main_thread():
        signal.signal(signal.SIGTERM, _raise_terminated)
    try:
        return _dispatch(args)
    except _user_error_types() as exc:
        print(f"trimule {args.command}: error: {_one_line(str(exc))}", file=sys.stderr)
        return 2
    except Terminated:
        print(f"trimule {args.command}: terminated (SIGTERM); nothing partial left behind", file=sys.stderr)
        return 128 + signal.SIGTERM
    except KeyboardInterrupt:
        print(f"trimule {args.command}: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
