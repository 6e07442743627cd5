"""A report written down: ``report.md`` (tables a paper could paste), ``results.csv``,
``results.json`` and ``generalisation.csv``, in a folder checked writable before any work."""

from __future__ import annotations

import csv
import json
from collections.abc import Sequence
from dataclasses import asdict
from pathlib import Path
from typing import Any

from flockctl.measure.stats import CI_METHOD, Summary
from flockctl.runs import RunError, check_received, stamp
from flockctl.study.gather import (
    AIM_ARRIVAL,
    AIM_SHARE,
    CONTACT_MARGIN,
    EPISODE_METRICS,
    MORE_CONTACT,
    NOT_CONVERGED,
    ONE_SEED,
    SAME,
    Report,
    Verdict,
)
from flockctl.study.plan import STUDY_FILE


def _num(x: float | None, fmt: str = ".1f") -> str:
    return "—" if x is None else format(x, fmt)


def _ci(s: Summary | None, fmt: str = ".1f", signed: bool = False) -> str:
    if s is None or s.mean is None:
        return "—"
    f = ("+" if signed else "") + fmt
    return f"{format(s.mean, f)} [{format(s.low or 0.0, f)}, {format(s.high or 0.0, f)}]"


def _verdict(winner: str) -> str:
    if winner == ONE_SEED:
        return "none: one training seed (the interval holds no seed variance)"
    if winner == SAME:
        return "none: the same law (the difference is float32 rounding)"
    if winner == NOT_CONVERGED:
        return "none: the constant tune did not converge (raise baseline.tune_budget)"
    if winner == MORE_CONTACT:
        floor, share = CONTACT_MARGIN
        return (
            f"none: learned wins on return with more collisions or incursions (past the "
            f"tuned law's + max({floor:g}, {share:.0%}) per episode)"
        )
    return "tie (interval includes 0)" if winner == Verdict.TIE else f"**{winner}**"


def markdown(report: Report) -> str:
    """``report.md``: tables a paper could paste."""
    lines = [
        "# Learned gain schedule vs tuned constant gains",
        "",
        f"Intervals: {CI_METHOD}; over training seeds × evaluation episodes a two-way "
        "bootstrap (whole seeds and whole episodes resampled), so an interval is about a "
        "new training seed flying new scenes. A cell names a winner only where the "
        "interval of the paired difference excludes 0. It meets the aim where, on every "
        f"training seed, the learned schedule beats the tuned law by ≥ {AIM_SHARE:.0%} of its "
        f"return with arrival ≥ {AIM_ARRIVAL:g} and no more collisions or incursions "
        "(within the margin above).",
        "",
        "| cell | seeds | learned return (mean [95 % CI]) | IQM | tuned return | "
        "learned − tuned (paired) | P(learned > tuned) | winner | meets the aim "
        "| training ended | arrival (learned / tuned) | steps (learned / tuned) "
        "| collisions (learned / tuned) | incursions (learned / tuned) |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    tail = [
        "",
        "## The tail",
        "",
        "The paired differences' median and IQM beside their mean, and the episodes that "
        "ended with a drone stranded (not landed at t_max), per side. " + _seen(report),
        "",
        "| cell | learned − tuned: mean | median | IQM | stranded, learned | stranded, tuned |",
        "|---|---|---|---|---|---|",
    ]
    for c in report.cells:
        lines.append(
            f"| {c.name} | {len(c.runs)} | {_ci(c.learned['return'])} | "
            f"{_num(c.learned['return'].iqm)} | {_ci(c.tuned['return'])} | "
            f"{_ci(c.difference, signed=True)} | {_ci(c.improvement, '.2f')} | "
            f"{_verdict(c.winner)}{_budget_bound(c.at_cap, len(c.runs))} | {c.aim()} | "
            f"{_ended(c.at_cap, len(c.runs))} | "
            f"{_num(c.learned['arrival_fraction'].mean, '.2f')} / "
            f"{_num(c.tuned['arrival_fraction'].mean, '.2f')} | "
            f"{_num(c.learned['steps'].mean)} / {_num(c.tuned['steps'].mean)} | "
            f"{_num(c.learned['collisions'].mean, '.2f')} / "
            f"{_num(c.tuned['collisions'].mean, '.2f')} | "
            f"{_num(c.learned['incursions'].mean, '.2f')} / "
            f"{_num(c.tuned['incursions'].mean, '.2f')} |"
        )
        d = c.difference
        tail.append(
            f"| {c.name} | {_num(d.mean if d else None, '+.2f')} | "
            f"{_num(c.median_difference, '+.2f')} | {_num(d.iqm if d else None, '+.2f')} | "
            f"{_share(c.stranded.get('learned'))} | {_share(c.stranded.get('tuned'))} |"
        )
    lines += tail
    lines += _yardsticks(report)
    lines += ["", "Tuned constant gains per cell (K_a, K_s, K_al, K_c, K_d):", ""]
    for c in report.cells:
        r = c.runs[0]
        lines.append(
            f"- {c.name}: [{', '.join(f'{g:.3g}' for g in r.gains)}] "
            f"({_relative(r.source, report.sources)}; {_search(r.tune)})"
        )
    lines += ["", "Reward per cell (the flocking term's normaliser: docs/model.md §3.1):", ""]
    lines += [f"- {c.name}: {c.reward or 'unknown (no saved config)'}" for c in report.cells]
    if report.generalisation:
        lines += [
            "",
            "## Generalisation to other N (shared policies, no retraining)",
            "",
            "Constant gains are tuned again at each N, the search started from the cell's "
            "own tuned gains (flown unchanged in the 'transferred' column). Arrival: mean "
            "share landed, learned / tuned; stranded: share of episodes with a drone not "
            "landed at t_max.",
            "",
            "| cell | N | learned return | tuned at N | learned − tuned | winner | "
            "transferred | arrival | stranded | wall time |",
            "|---|---|---|---|---|---|---|---|---|---|",
        ]
        for g in report.generalisation:
            moved = _ci(g.transferred) if g.transferred is not None else "–"
            lines.append(
                f"| {g.cell} | {g.n:,} | {_ci(g.learned)} | {_ci(g.tuned)} | "
                f"{_ci(g.difference, signed=True)} | {_verdict(g.winner)} | {moved} | "
                f"{g.arrival[0]:.3f} / {g.arrival[1]:.3f} | "
                f"{g.stranded[0]:.2f} / {g.stranded[1]:.2f} | {g.seconds / 60:.1f} min |"
            )
        lines += _yardsticks_at_n(report)
    if report.skipped:
        lines += ["", "Left out:", "", *(f"- {s}" for s in report.skipped)]
    return "\n".join(lines) + "\n"


def _yardsticks(report: Report) -> list[str]:
    """The table between the two yardsticks, for the cells whose tune has a feedback law."""
    cells = [c for c in report.cells if c.headroom is not None]
    if not cells:
        return []
    lines = [
        "",
        "## Between the two yardsticks",
        "",
        "The tuned feedback law (docs/model.md §6.1) beside the tuned constant law on the same "
        "episodes. Headroom: feedback − constant, paired; where its interval lies above 0, the "
        "share of it the learner takes, (learned − constant) / headroom, with the two-way "
        "interval. The verdict: no headroom, the learner's share, or a learner that beats the "
        "feedback law (with the contact rule above).",
        "",
        "| cell | tuned constant | feedback law | headroom (feedback − constant) | "
        "learned − feedback | share of the headroom | verdict | contact, feedback law "
        "(collisions / incursions) |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for c in cells:
        lines.append(
            f"| {c.name} | {_ci(c.tuned['return'])} | {_ci(c.feedback['return'])} | "
            f"{_ci(c.headroom, signed=True)} | {_ci(c.above_feedback, signed=True)} | "
            f"{_share_text(c.share)} | "
            f"{_verdict(c.verdict)} | {_num(c.feedback['collisions'].mean, '.2f')} / "
            f"{_num(c.feedback['incursions'].mean, '.2f')} |"
        )
    return lines


def _share_text(share: tuple[float, float, float] | None) -> str:
    return f"{share[0]:.0%} [{share[1]:.0%}, {share[2]:.0%}]" if share else "–"


def _yardsticks_at_n(report: Report) -> list[str]:
    """The N matrix between the two yardsticks: the rows whose cell has a feedback law,
    tuned again at that N from that N's constant tune."""
    rows_ = [g for g in report.generalisation if g.headroom is not None]
    if not rows_:
        return []
    lines = [
        "",
        "Between the two yardsticks at each N: the feedback law tuned again there, from the "
        "constant law tuned there; headroom and share as in the cells' table.",
        "",
        "| cell | N | tuned constant | feedback law | headroom (feedback − constant) | "
        "learned − feedback | share of the headroom | verdict |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for g in rows_:
        lines.append(
            f"| {g.cell} | {g.n:,} | {_ci(g.tuned)} | {_ci(g.feedback)} | "
            f"{_ci(g.headroom, signed=True)} | {_ci(g.above_feedback, signed=True)} | "
            f"{_share_text(g.share)} | {_verdict(g.verdict)} |"
        )
    return lines


def _search(search: dict[str, Any]) -> str:
    """How a cell's tune went, from its ``search.json``: converged or not, its runs, how far
    apart those that converged ended; the feedback law's search after it."""
    if "converged" not in search:
        return "its search record is missing"
    runs = len(search.get("runs", [])) or int(search.get("restarts", 0)) + 1
    spread = search.get("restart_spread")
    apart = f", ending {spread:.3g} apart" if isinstance(spread, int | float) else ""
    how = "converged" if search["converged"] else "did not converge"
    text = (
        f"{how} in {search.get('rounds', '?')} rounds, {runs} run{'s' if runs != 1 else ''}{apart}"
    )
    law = search.get("feedback")
    if isinstance(law, dict):
        text += "; feedback law " + ("converged" if law.get("converged") else "did not converge")
    return text


def _ended(at_cap: int, trials: int) -> str:
    """``5 plateaued``, ``3 plateaued, 2 at the cap``."""
    parts = [f"{trials - at_cap} plateaued"] if trials > at_cap else []
    return ", ".join([*parts, f"{at_cap} at the cap"] if at_cap else parts)


def _budget_bound(at_cap: int, trials: int) -> str:
    """The mark of a cell some of whose trials ran to the cap: its verdict may move."""
    if not at_cap:
        return ""
    return f" (budget-bound: {at_cap} of {trials} trials at the cap, the verdict may move)"


def _share(counted: tuple[int, int] | None) -> str:
    """``k / n (p %)``, or a dash where the runs recorded no arrival fraction."""
    if counted is None:
        return "–"
    k, n = counted
    return f"{k} / {n} ({100 * k / max(n, 1):.0f} %)"


def _seen(report: Report) -> str:
    """How likely an event of 5 % of episodes shows in one seed's evaluation."""
    per_seed = sorted({len(c.runs[0].episodes) for c in report.cells})
    if not per_seed:
        return ""
    n = per_seed[0]
    return (
        f"With {n} evaluation episodes per seed, an event of 5 % of episodes shows at least "
        f"once in a seed's evaluation with probability {1 - 0.95**n:.0%} (59 episodes make "
        "it 95 %)."
    )


def _relative(path: str, sources: Sequence[Path]) -> str:
    """``path`` relative to the source folder it lies in, if any."""
    for src in sources:
        try:
            return str(Path(path).relative_to(src))
        except ValueError:
            continue
    return path


def _interval(name: str, s: Summary | None) -> dict[str, Any]:
    """``s``'s mean and interval as ``name_mean``, ``name_ci_low``, … (none for None)."""
    return {f"{name}_{k}": v for k, v in (s.as_dict() if s else {}).items() if k != "n"}


def rows(report: Report) -> list[dict[str, Any]]:
    """One row per cell, as ``results.csv`` holds them."""
    out = []
    for c in report.cells:
        row: dict[str, Any] = {
            "cell": c.name,
            "seeds": len(c.runs),
            "winner": c.winner,
            "meets_aim": c.aim(),
            "plateaued": len(c.runs) - c.at_cap,
            "at_cap": c.at_cap,
        }
        for side in ("learned", "tuned"):
            for key in EPISODE_METRICS:
                s = getattr(c, side)[key]
                row |= {f"{side}_{key}_{k}": v for k, v in s.as_dict().items() if k != "n"}
        for name, s in (("difference", c.difference), ("improvement", c.improvement)):
            row |= _interval(name, s)
        row["difference_median"] = c.median_difference
        for side in ("learned", "tuned"):
            k, n = c.stranded.get(side, (None, None))
            row |= {f"{side}_stranded_episodes": k, f"{side}_episodes": n}
        if c.headroom is not None:
            row["verdict"] = c.verdict
            row["feedback_return_mean"] = c.feedback["return"].mean
            row |= _interval("headroom", c.headroom) | _interval("above_feedback", c.above_feedback)
            share = c.share or (None, None, None)
            row |= dict(zip(("share", "share_ci_low", "share_ci_high"), share, strict=True))
        row["tune_converged"] = c.tune_converged
        row["tune_restart_spread"] = c.runs[0].tune.get("restart_spread")
        row["tuned_gains"] = " ".join(f"{g:.6g}" for g in c.runs[0].gains)
        row["reward"] = c.reward
        out.append(row)
    return out


def as_json(report: Report) -> dict[str, Any]:
    """``results.json``."""
    return {
        "ci": CI_METHOD,
        "sources": [str(s) for s in report.sources],
        "cells": rows(report),
        "runs": {c.name: [str(r.run.path) for r in c.runs] for c in report.cells},
        "generalisation": [
            {**asdict(g), "winner": g.winner, "verdict": g.verdict} for g in report.generalisation
        ],
        "skipped": report.skipped,
    }


def output_folder(sources: Sequence[Path], out: Path | None = None) -> Path:
    """Where a report of ``sources`` goes, made (and checked writable) now: ``out``, else
    the first study's ``report/``, else a new ``<stamp>_report`` folder under the runs root."""
    from flockctl.runs import make_folder, runs_root

    if out is None:
        study = next((s for s in sources if (s / STUDY_FILE).is_file()), None)
        if study is None:
            return make_folder(runs_root(), f"{stamp()}_report")
        out = study / "report"
    if out.is_symlink():
        raise RunError(f"--out {out} is a symbolic link, not a folder")
    if out.exists() and not out.is_dir():
        raise RunError(f"--out {out} is a file, not a folder")
    if out.is_dir():
        check_received(out)  # before any work: nothing already there is written through
    try:
        out.mkdir(parents=True, exist_ok=True)
        probe = out / ".writable"
        probe.touch()
        probe.unlink()
    except OSError as exc:
        raise RunError(f"cannot write the report to {out}: {exc.strerror or exc}") from None
    return out


def write(report: Report, out: Path) -> list[Path]:
    """Write ``report.md``, ``results.csv``, ``results.json`` (and ``generalisation.csv``)
    into ``out``; the figures are ``flockctl.plots.study.study_figures``'s."""
    out.mkdir(parents=True, exist_ok=True)
    check_received(out)  # a report folder written before: nothing in it is followed
    (out / "report.md").write_text(markdown(report))
    table = rows(report)
    with (out / "results.csv").open("w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=list(dict.fromkeys(k for r in table for k in r)))
        w.writeheader()
        w.writerows(table)
    if report.generalisation:
        with (out / "generalisation.csv").open("w", newline="") as f:
            gen = [
                {
                    "cell": g.cell,
                    "n": g.n,
                    **{f"learned_{k}": v for k, v in g.learned.as_dict().items()},
                    **{f"tuned_{k}": v for k, v in g.tuned.as_dict().items()},
                    **{f"difference_{k}": v for k, v in g.difference.as_dict().items()},
                    "winner": g.winner,
                    "verdict": g.verdict,
                    "tune_converged": g.tune_converged,
                    "feedback_mean": g.feedback.mean if g.feedback else None,
                    **_interval("headroom", g.headroom),
                    **_interval("above_feedback", g.above_feedback),
                    "share": g.share[0] if g.share else None,
                    "share_ci_low": g.share[1] if g.share else None,
                    "share_ci_high": g.share[2] if g.share else None,
                    "transferred_mean": g.transferred.mean if g.transferred else None,
                    "learned_arrival": g.arrival[0],
                    "tuned_arrival": g.arrival[1],
                    "learned_stranded": g.stranded[0],
                    "tuned_stranded": g.stranded[1],
                    "seconds": g.seconds,
                }
                for g in report.generalisation
            ]
            w = csv.DictWriter(f, fieldnames=list(dict.fromkeys(k for r in gen for k in r)))
            w.writeheader()
            w.writerows(gen)
    (out / "results.json").write_text(json.dumps(as_json(report), indent=2, allow_nan=False))
    written = [out / "report.md", out / "results.csv", out / "results.json"]
    return written + ([out / "generalisation.csv"] if report.generalisation else [])
