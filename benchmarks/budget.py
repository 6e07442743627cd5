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


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("studies", nargs="+", type=Path)
    ap.add_argument("--budgets", default="2000000,4000000,6000000")
    args = ap.parse_args()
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
