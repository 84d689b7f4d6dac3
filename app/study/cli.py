"""The study's flags on `trimule experiments` (kept here so that app/cli.py stays a thin dispatcher)."""

from __future__ import annotations

import argparse

STUDY_FLAGS = ("trials", "jobs", "scheduler", "cases", "budget_trials", "identification_views")


def _positive(text: str) -> int:
    try:
        n = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a positive integer, got {text!r}") from None
    if n < 1:
        raise argparse.ArgumentTypeError(f"expected a positive integer, got {n}")
    return n


def _identification_views(text: str) -> int:
    try:
        n = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected an integer 12..40, got {text!r}") from None
    if not 12 <= n <= 40:
        raise argparse.ArgumentTypeError(f"expected an integer 12..40, got {n}")
    return n


def _count(text: str) -> int:
    try:
        n = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected an integer >= 0, got {text!r}") from None
    if n < 0:
        raise argparse.ArgumentTypeError(f"expected an integer >= 0, got {n}")
    return n


SCHEDULER_SCHEMES = ("tcp", "tls", "ws", "wss", "ucx")
"""Dask's comm protocols for ``--scheduler`` (``inproc`` is for one process: no use here)."""


def scheduler_arg(text: str) -> str:
    """argparse type of ``--scheduler``: ``[PROTOCOL://]HOST:PORT`` (Dask's address), checked before
    Dask sees it (Dask raised a traceback on ``http://...`` and on garbage)."""
    from urllib.parse import urlsplit

    shown = text[:60]
    scheme, sep, rest = text.partition("://")
    if not sep:
        scheme, rest = "tcp", text
    if scheme not in SCHEDULER_SCHEMES:
        raise argparse.ArgumentTypeError(
            f"--scheduler {shown!r}: protocol must be one of {', '.join(SCHEDULER_SCHEMES)} (e.g. tcp://HOST:8786)"
        )
    try:
        parts = urlsplit(f"//{rest}")
        port = parts.port
    except ValueError:
        port = None
    if not parts.hostname or port is None or not 1 <= port <= 65535 or parts.path or any(c.isspace() for c in text):
        raise argparse.ArgumentTypeError(f"--scheduler {shown!r}: expected [tcp://]HOST:PORT, e.g. tcp://10.0.0.5:8786")
    return text


def add_study_arguments(p: argparse.ArgumentParser) -> None:
    """``--profile P --trials N [--jobs J] [--scheduler ADDRESS] [--cases A,B] [--budget-trials N]``."""
    g = p.add_argument_group("Monte-Carlo study (with --profile)")
    g.add_argument("--profile", help="error profile: ideal, realistic or a TOML file; runs the Monte-Carlo study")
    g.add_argument("--trials", type=_positive, help="trials per case (default 100)")
    g.add_argument("--jobs", type=_positive, help="local worker processes (default: all cores)")
    g.add_argument(
        "--scheduler",
        type=scheduler_arg,
        help="Dask scheduler address (tcp://HOST:8786): run the trials on its workers",
    )
    g.add_argument(
        "--cases", help="comma-separated cases (default: random-s1,random-s2,random-s3,case-c; also case-a, case-b)"
    )
    g.add_argument(
        "--budget-trials",
        type=_count,
        help="trials per group of error sources for the budget (default min(trials, 6), 0 = none)",
    )
    g.add_argument(
        "--identification-views",
        type=_identification_views,
        help="images of ours' robot identification at each case's station, 12..40 (default 40)",
    )


def refuse_study_flags(args: argparse.Namespace) -> None:
    """The study's flags mean nothing without --profile: refuse them by name."""
    from app.station.errors import ScenarioError

    for name in STUDY_FLAGS:
        if getattr(args, name, None) is not None:
            raise ScenarioError(f"--{name.replace('_', '-')} needs --profile (ideal, realistic or a TOML file)")


def run_from_args(args: argparse.Namespace) -> int:
    """`trimule experiments --profile ...`."""
    from app.station.errors import ScenarioError

    if args.scenario or args.quick:
        raise ScenarioError("--profile runs the Monte-Carlo study; --scenario and --quick belong to the paper tables")
    from app.study.run import run_study

    run_study(
        args.profile,
        args.trials or 100,
        jobs=args.jobs,
        scheduler=args.scheduler,
        json_path=args.json_path,
        seed=args.seed,
        cases=args.cases,
        budget_trials=args.budget_trials,
        identification_views=args.identification_views or 40,
    )
    return 0
