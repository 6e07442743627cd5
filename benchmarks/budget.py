"""What a larger training budget buys: the periodic evaluation's best return by 2M, 4M and 6M
steps, over the start, per cell of finished studies.

Every trial of a study evaluates its policy every ``train.eval_every`` steps on the same 30
paired selection episodes, step 0 (the tuned law it starts from) included. For each cell
this prints, averaged over its training seeds, how far the best of those evaluations up to a
budget lies above step 0's: the gain a trial stopped at that budget would have selected.
These are selection-episode scores (the best of several is flattered a little); the
studies' fresh-seed evaluation is `flockctl report`'s.

    python benchmarks/budget.py runs/<study> [runs/<study> ...]
    python benchmarks/budget.py runs/<study> --budgets 1000000,2000000,6000000
    python benchmarks/budget.py runs/<study> --rule 3,0.5    # where train.until=plateau stops

With ``--rule PATIENCE,TOLERANCE`` it replays the plateau rule (``flockctl.learn.stopping``)
on each trial's curve instead: per cell, the mean step it would have stopped at and how much
of the best by the last budget the best at that step gives up (0 when the rule lost nothing).
A trial folder (its ``evals.csv``) may stand in for a study; trials of one folder name
(``nofly_s0`` …) form a cell.
"""

from __future__ import annotations

import argparse
import csv
import json
import statistics
from pathlib import Path


def gains(evals: Path, budgets: list[int]) -> list[float] | None:
    """Best return up to each budget minus step 0's, or None if the trial did not reach the
    last budget."""
    rows = list(csv.DictReader(evals.open()))
    if not rows or int(rows[-1]["timesteps"]) < budgets[-1] * 0.98:
        return None
    start = float(rows[0]["return"])
    return [
        max(float(r["return"]) for r in rows if int(r["timesteps"]) <= b * 1.0001) - start
        for b in budgets
    ]


def stops(evals: Path, patience: int, tolerance: float) -> tuple[int, float] | None:
    """Where the plateau rule would have stopped a finished trial's curve, and the best by
    then minus the best of the whole curve (≤ 0); None for an empty curve."""
    from flockctl.learn.stopping import plateaued

    rows = [(int(r["timesteps"]), float(r["return"])) for r in csv.DictReader(evals.open())]
    if not rows:
        return None
    returns = [r for _, r in rows]
    for k in range(1, len(rows) + 1):
        if plateaued(returns[:k], patience, tolerance):
            return rows[k - 1][0], max(returns[:k]) - max(returns)
    return rows[-1][0], 0.0


def curves(path: Path) -> tuple[str, dict[str, list[Path]]]:
    """A study's curves by cell, or a trial folder's as a cell of its own."""
    if (path / "study.json").is_file():
        info = json.loads((path / "study.json").read_text())
        cells: dict[str, list[Path]] = {}
        for trial in info["trials"]:
            evals = path / trial["run"] / "evals.csv"
            if evals.is_file():
                cells.setdefault(trial["cell"], []).append(evals)
        return str(info["experiment"]), cells
    evals = next(p for p in (path / "evals.csv", path / "run" / "evals.csv") if p.is_file())
    return path.parent.name, {path.name.rsplit("_s", 1)[0]: [evals]}


def rule(paths: list[Path], patience: int, tolerance: float) -> None:
    """Print, per cell, where the plateau rule stops and what it gives up."""
    merged: dict[str, list[tuple[int, float]]] = {}
    for path in paths:
        name, cells = curves(path)
        for cell, files in cells.items():
            got = [s for f in files if (s := stops(f, patience, tolerance)) is not None]
            merged.setdefault(f"{name} / {cell}", []).extend(got)
    print(f"plateau rule: patience {patience}, tolerance {tolerance:g}")
    print(f"{'study / cell':<40} {'seeds':>5} {'stops at':>10} {'latest':>10} {'gives up':>9}")
    for name, got in merged.items():
        at = statistics.mean(s for s, _ in got)
        print(
            f"{name:<40} {len(got):>5} {at / 1e6:>9.2f}M {max(s for s, _ in got) / 1e6:>9.2f}M "
            f"{statistics.mean(g for _, g in got):>+9.2f}"
        )


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("studies", nargs="+", type=Path)
    ap.add_argument("--budgets", default="2000000,4000000,6000000")
    ap.add_argument("--rule", help="PATIENCE,TOLERANCE: replay the plateau rule instead")
    args = ap.parse_args()
    if args.rule:
        patience, tolerance = args.rule.split(",")
        rule(args.studies, int(patience), float(tolerance))
        return
    budgets = [int(b) for b in args.budgets.split(",")]
    head = "".join(f" {f'by {b / 1e6:g}M':>9}" for b in budgets)
    print(f"{'study / cell':<48} {'seeds':>5}{head}")
    for study in args.studies:
        info = json.loads((study / "study.json").read_text())
        cells: dict[str, list[list[float]]] = {}
        for trial in info["trials"]:
            evals = study / trial["run"] / "evals.csv"
            got = gains(evals, budgets) if evals.is_file() else None
            if got is not None:
                cells.setdefault(trial["cell"], []).append(got)
        for cell, rows in cells.items():
            name = f"{info['experiment']} / {cell}"
            means = "".join(f" {statistics.mean(c):>+9.2f}" for c in zip(*rows, strict=True))
            print(f"{name:<48} {len(rows):>5}{means}")


if __name__ == "__main__":
    main()
