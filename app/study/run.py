"""`trimule experiments --profile P --trials N`: the Monte-Carlo study, its budget, its JSON.

Writes DESIGN.md's keys: ``profile`` (name and every level by key), ``trials``,
``methods.<method>.cases.<case>`` (mean/p95 with its bootstrap ``p95_ci``/max of the worst-axis
hole error and the orientation error, failures, trials; the pooled ``uncalibrated-stations`` and
``all`` beside the cases), ``budget`` (each group of error sources alone at its profile levels:
our p95 on the uncalibrated stations), ``diagnostics`` (per trial, scored from the truth:
``robot_nonrigid_rms_mm``, ``robot_rms_mm``) and ``rows`` (one per trial, case and method).
Beside them: ``paper_published`` (a), ``ratios``, ``timing``.
"""

from __future__ import annotations

import json
import time
from collections.abc import Sequence

import numpy as np

from app.study.cases import parse_cases, transfer_cases
from app.study.cell import budget_group_levels, level_dict, load_levels
from app.study.executors import open_executor, run_all
from app.study.methods import METHOD_LABELS, METHODS
from app.study.summary import TRANSFER, fmt, print_table, published, stats, summarise
from app.study.trial import Row, TrialResult, TrialSpec, study_robot_accuracy_mm
from app.system.files import write_text_atomic


class StudyArgumentError(ValueError):
    pass


BUDGET_TRIALS = 6
"""Default trials per budget group (``--budget-trials``): 12 groups of ours-only trials on the
uncalibrated stations cost about as much as 40 main trials."""


def _budget(
    results: Sequence[TrialResult], sources: Sequence[tuple[str, str, dict[str, float]]]
) -> list[dict[str, object]]:
    """Per group of sources: our p95 (hole, orientation) with only that group on, its share of the
    sum of squares."""
    out = []
    for name, behaviour, keys in sources:
        rows = [r for res in results if res.spec.tag == name for r in res.rows if r.method == "ours"]
        ok = [r for r in rows if r.failure is None]
        h = stats([r.hole_error_mm for r in ok], [r.trial for r in ok])  # type: ignore[misc]
        o = stats([r.orientation_error_deg for r in ok], [r.trial for r in ok])  # type: ignore[misc]
        out.append(
            {
                "source": name,
                "behaviour": behaviour,
                "level": keys,
                "trials": len({r.trial for r in rows}),
                "ours_p95_mm": h["p95"],
                "ours_p95_ci_mm": h["p95_ci"],
                "ours_p95_deg": o["p95"],
                "ours_max_mm": h["max"],
                "failures": len(rows) - len(ok),
            }
        )
    squares = sum((b["ours_p95_mm"] or 0.0) ** 2 for b in out if b["source"] != "none")  # type: ignore[operator]
    for b in out:
        # Share of the root-sum-square of the single-group p95s: how much of the error each
        # group would explain if they added independently.
        on = b["source"] != "none" and squares > 0
        b["share_pct"] = 100.0 * (b["ours_p95_mm"] or 0.0) ** 2 / squares if on else None  # type: ignore[operator]
    return out


def print_budget(budget: Sequence[dict[str, object]], trials: int, cases: Sequence[str], all_p95: float | None) -> None:
    print(
        f"\n== Error budget: each group of sources alone at its profile levels ({trials} trials per group; "
        f"ours only; cases {', '.join(cases)})"
    )
    print(
        f"   {'source group':<29} {'behaviour':<23} | ours p95 hole [mm] [95 % CI]        p95 orient. [deg] "
        "| share of Σp95² | failed"
    )
    for b in budget:
        share = "–" if b["share_pct"] is None else f"{b['share_pct']:5.1f} %"
        ci = b["ours_p95_ci_mm"]
        ci_text = "" if ci is None else f"[{ci[0]:.4f}, {ci[1]:.4f}]"  # type: ignore[index]
        print(
            f"   {b['source']:<29} {b['behaviour']:<23} | {fmt(b['ours_p95_mm'], 4):>8} {ci_text:>18} "
            f"{fmt(b['ours_p95_deg'], 5):>17} | {share:>13} | {b['failures']}"
        )
    for b in budget:
        if b["level"]:
            print(f"   {b['source']}: " + ", ".join(f"{k} = {v:g}" for k, v in b["level"].items()))  # type: ignore[union-attr]
    if all_p95 is not None:
        print(f"   all sources together (main study, same cases): ours p95 {all_p95:.4f} mm")


def _ratios(summary: dict[str, object], group: str) -> dict[str, float | None]:
    """p95 of each method over ours' at p95, hole and orientation, in ``group``."""

    def p95(method: str, what: str) -> float | None:
        m = summary.get(method)
        return None if m is None else m["cases"][group][what]["p95"]  # type: ignore[index]

    out: dict[str, float | None] = {}
    base_h, base_o = p95("ours", "hole_error_mm"), p95("ours", "orientation_error_deg")
    for method in summary:
        if method == "ours":
            continue
        h, o = p95(method, "hole_error_mm"), p95(method, "orientation_error_deg")
        out[f"{method}_over_ours_hole"] = None if h is None or not base_h else h / base_h
        out[f"{method}_over_ours_orientation"] = None if o is None or not base_o else o / base_o
    return out


def _queue_position(k: int, n_main: int, n_budget: int) -> tuple[float, int]:
    """Where item ``k`` of (main, then budget) goes in the interleaved queue: by its fraction of its list."""
    if k < n_main:
        return ((k + 0.5) / n_main, 0)
    return ((k - n_main + 0.5) / max(n_budget, 1), 1)


def _partial_writer(path: str | None):
    """A callback appending each trial's rows and diagnostics to ``path`` (JSON lines); None: no-op."""
    if path is None:
        return None
    with open(path, "w", encoding="utf-8"):
        pass  # a fresh record per run

    def write(result: TrialResult) -> None:
        line = {
            "trial": result.spec.trial,
            "tag": result.spec.tag,
            "diagnostics": result.diagnostics,
            "rows": [r.as_dict() for r in result.rows],
            "total_s": result.timings.get("total_s"),
        }
        with open(path, "a", encoding="utf-8") as f:
            f.write(json.dumps(line) + "\n")

    return write


def METHODS_LABEL(method: str) -> str:  # noqa: N802 (reads as a table lookup)
    return METHOD_LABELS.get(method, method)


def sources_line(levels) -> str:
    """Which error sources the figures include, rigid or varying (for the printed table)."""
    from app.study.cell import BUDGET_GROUPS

    on = [f"{name} ({behaviour})" for name, behaviour, keys in BUDGET_GROUPS if any(getattr(levels, k) for k in keys)]
    return (
        "every source of the profile at once: "
        + ("; ".join(on) if on else "none (ideal)")
        + ("; plus the hidden platform deviation D (rigid per station)")
    )


def run_study(
    profile: str,
    trials: int,
    *,
    jobs: int | None = None,
    scheduler: str | None = None,
    json_path: str | None = None,
    seed: int = 0,
    cases: str | None = None,
    budget_trials: int | None = None,
    calibration_poses: int = 12,
    identification_views: int = 40,
) -> dict[str, object]:
    """The study: ``trials`` per case under ``profile``, every method on the same images; budget; JSON.

    ``identification_views``: images of ours' robot identification at each case's station."""
    if trials < 1:
        raise StudyArgumentError(f"--trials: expected >= 1, got {trials}")
    if jobs is not None and jobs < 1:
        raise StudyArgumentError(f"--jobs: expected >= 1, got {jobs}")
    name, levels = load_levels(profile)
    case_names = parse_cases(cases)
    methods = tuple(METHODS)
    n_budget = min(trials, BUDGET_TRIALS) if budget_trials is None else budget_trials
    groups = budget_group_levels(levels) if n_budget > 0 else []
    if groups:  # the floor: every source off (what is left is the pipeline's own limit)
        groups = [("none", "–", {}, levels.scaled(0.0)), *groups]
    # The budget is ours' and is judged where the study leads: on the uncalibrated stations.
    budget_cases = tuple(transfer_cases(list(case_names))) or case_names
    accuracy_mm = study_robot_accuracy_mm(levels)
    specs = [
        TrialSpec(
            i,
            seed,
            levels,
            case_names,
            methods,
            calibration_poses,
            identification_views=identification_views,
            robot_accuracy_mm=accuracy_mm,
        )
        for i in range(trials)
    ]
    # Budget trial i draws every variate as main trial i does (the error model draws them all
    # whatever the levels), so each group alone is exactly its share of those trials' draws.
    budget_specs = [  # trial-major: an interrupted run has a few trials of EVERY group
        TrialSpec(
            i,
            seed,
            lv,
            budget_cases,
            ("ours",),
            calibration_poses,
            tag=group,
            identification_views=identification_views,
            robot_accuracy_mm=accuracy_mm,
        )
        for i in range(n_budget)
        for group, _, _, lv in groups
    ]
    t0 = time.perf_counter()
    with open_executor(jobs, scheduler) as (executor, where):
        print(
            f"[study] profile {name}: {trials} trials x {len(case_names)} cases x {len(methods)} methods on {where}"
            + (f"; budget {len(groups)} groups x {n_budget} trials" if groups else ""),
            flush=True,
        )
        # Main and budget trials interleaved in one queue, each result appended to a JSON-lines
        # record as it arrives: an interrupted run still holds a fair share of both.
        order = sorted(
            range(len(specs) + len(budget_specs)), key=lambda k: _queue_position(k, len(specs), len(budget_specs))
        )
        queue = [(specs + budget_specs)[k] for k in order]
        record = _partial_writer(f"{json_path}.partial.jsonl" if json_path else None)
        done = run_all(executor, queue, label=f"profile {name} (+ budget)", on_result=record)
        results = [r for r in done if not r.spec.tag]
        budget_results = [r for r in done if r.spec.tag]
    elapsed = time.perf_counter() - t0
    return report(
        name, levels, seed, case_names, methods, results, budget_results, groups, n_budget, budget_cases,
        elapsed=elapsed, where=where, json_path=json_path,
    )  # fmt: skip


AXES_METHODS = ("ours", "ours_without_identification", "ours_tool_set", "ours_test_spot")
"""Methods whose hole error the report splits into the plate's plane and the drilling direction."""


def _hole_axes(rows: Sequence[Row], methods: Sequence[str], case_names: Sequence[str]) -> dict[str, dict[str, object]]:
    """For `AXES_METHODS`: stats of the worst in-plane (x, y of B) and along-drill (z) hole error
    per case-trial, over the uncalibrated stations (all cases when there are none)."""
    cases = set(transfer_cases(list(case_names))) or set(case_names)
    out: dict[str, dict[str, object]] = {}
    for method in (m for m in AXES_METHODS if m in methods):
        ok = [r for r in rows if r.method == method and r.case in cases and r.hole_axes_mm is not None]
        trials = [r.trial for r in ok]
        out[method] = {
            "cases": ", ".join(sorted(cases)),
            "in_plane_mm": stats([max(r.hole_axes_mm[:2]) for r in ok], trials),  # type: ignore[index]
            "along_drill_mm": stats([r.hole_axes_mm[2] for r in ok], trials),  # type: ignore[index]
        }
    return out


def _ci_text(s: dict[str, object]) -> str:
    ci = s.get("p95_ci")
    return f"[{ci[0]:.3f}, {ci[1]:.3f}]" if isinstance(ci, list) else ""


def report(
    name: str,
    levels,
    seed: int,
    case_names: Sequence[str],
    methods: Sequence[str],
    results: Sequence[TrialResult],
    budget_results: Sequence[TrialResult],
    groups: Sequence[tuple[str, str, dict[str, float], object]],
    n_budget: int,
    budget_cases: Sequence[str],
    *,
    elapsed: float,
    where: str,
    json_path: str | None,
    partial: bool = False,
) -> dict[str, object]:
    """Print the table (led by the uncalibrated stations), ratios, diagnostics and budget; write the JSON."""
    trials = len(results)
    budget_specs = budget_results
    rows: list[Row] = [r for res in results for r in res.rows]
    summary = summarise(rows, methods, case_names)
    paper = published(case_names)
    title = f"Monte-Carlo study, profile {name}: {trials} trials per case, seed {seed}"
    print_table(summary, paper, case_names, title + (" (PARTIAL: an interrupted run's record)" if partial else ""))
    print(f"   error sources in every figure above: {sources_line(levels)}")
    lead = TRANSFER if TRANSFER in summary["ours"]["cases"] else "all"  # type: ignore[index]
    ratios = _ratios(summary, lead)
    print(
        f"   p95 / ours' p95 ({lead}), hole / orientation: "
        + ", ".join(
            f"{METHODS_LABEL(m)} {fmt(ratios.get(f'{m}_over_ours_hole'), 1)} / "
            f"{fmt(ratios.get(f'{m}_over_ours_orientation'), 1)}"
            for m in methods
            if m != "ours"
        )
    )
    axes = _hole_axes(rows, methods, case_names)
    for method, a in axes.items():
        print(
            f"   {METHODS_LABEL(method)}, {a['cases']}: in the plate's plane (x, y of B) p95 "
            f"{fmt(a['in_plane_mm']['p95'], 3)} mm {_ci_text(a['in_plane_mm'])}, along the drill (z) p95 "
            f"{fmt(a['along_drill_mm']['p95'], 3)} mm {_ci_text(a['along_drill_mm'])}"
        )
    diagnostics = [{"trial": r.spec.trial, **r.diagnostics} for r in results]
    nonrigid = [d["robot_nonrigid_rms_mm"] for d in diagnostics if d.get("robot_nonrigid_rms_mm") is not None]
    if nonrigid:
        print(
            f"   diagnostics (from the truth): robot non-rigid RMS over the workspace mean {np.mean(nonrigid):.4f} mm "
            f"(min {np.min(nonrigid):.4f}, max {np.max(nonrigid):.4f}, {len(nonrigid)} trials)"
        )
    ours_lead = summary["ours"]["cases"][lead]["hole_error_mm"]["p95"]  # type: ignore[index]
    budget = _budget(budget_results, [(g, b, k) for g, b, k, _ in groups])
    if groups:
        print_budget(budget, n_budget, budget_cases, ours_lead)
    timing = {
        k: float(np.mean([r.timings.get(k, 0.0) for r in results]))
        for k in sorted({k for r in results for k in r.timings})
    }
    per_min = (trials + len(budget_results)) / elapsed * 60.0 if elapsed > 0 else None
    budget_note = f" and {len(budget_specs)} budget trials" if budget_specs else ""
    mean_trial = timing.get("total_s", float("nan"))
    print(f"\n   {trials} trials{budget_note} in {elapsed:.0f} s ({where}); mean main trial {mean_trial:.2f} s")
    doc: dict[str, object] = {
        "profile": {"name": name, "errors": level_dict(levels)},
        "robot_accuracy_mm": study_robot_accuracy_mm(levels),  # ours' identification prior (the stated class)
        "trials": trials,
        "seed": seed,
        "cases": list(case_names),
        "methods": summary,
        "paper_published": paper,
        "ratios": {"group": lead, **ratios},
        "budget": budget,
        "budget_trials": n_budget,
        "budget_cases": list(budget_cases),
        "hole_axes": axes,
        "diagnostics": {
            "robot_nonrigid_rms_mm_mean": float(np.mean(nonrigid)) if nonrigid else None,
            "per_trial": diagnostics,
        },
        "timing": {"elapsed_s": elapsed, "where": where, "mean_trial_s": timing, "trials_per_min": per_min},
        "rows": [r.as_dict() for r in rows] + [r.as_dict() for res in budget_results for r in res.rows],
    }
    if partial:
        doc["partial"] = True
    if json_path:
        write_text_atomic(json_path, json.dumps(doc, indent=1) + "\n")
        print(f"[study] wrote {json_path}", flush=True)
    return doc


def report_partial(record: str, profile: str, cases: str | None = None, seed: int = 0, json_path: str | None = None):
    """`report` from the JSON-lines record of a run that did not finish (``<json>.partial.jsonl``):
    the trials that completed, main and budget (the queue interleaves them)."""
    name, levels = load_levels(profile)
    case_names = parse_cases(cases)
    methods = tuple(METHODS)
    groups = [("none", "–", {}, levels.scaled(0.0)), *budget_group_levels(levels)]
    budget_cases = tuple(transfer_cases(list(case_names))) or case_names
    results, budget_results = [], []
    with open(record, encoding="utf-8") as f:
        for line in f:
            d = json.loads(line)
            rows = tuple(
                Row(
                    r["trial"],
                    r["case"],
                    r["method"],
                    r["hole_error_mm"],
                    r["orientation_error_deg"],
                    r["failure"],
                    d["tag"],
                    tuple(r["hole_axes_mm"]) if r.get("hole_axes_mm") else None,
                )  # fmt: skip
                for r in d["rows"]
            )
            spec = TrialSpec(d["trial"], seed, levels, case_names, methods, tag=d["tag"])
            res = TrialResult(spec, rows, {"total_s": d["total_s"] or 0.0}, d["diagnostics"])
            (budget_results if d["tag"] else results).append(res)
    results.sort(key=lambda r: r.spec.trial)
    n_budget = max([sum(1 for r in budget_results if r.spec.tag == g) for g, *_ in groups] or [0])
    return report(
        name, levels, seed, case_names, methods, results, budget_results, groups, n_budget, budget_cases,
        elapsed=float("nan"), where="partial record", json_path=json_path, partial=True,
    )  # fmt: skip
