"""When training stops: at its budget, or once the periodic evaluations stop improving.

Under ``train.until: plateau`` a run stops at the first periodic evaluation where the best
evaluation so far has gained less than ``train.plateau_tolerance`` over the last
``train.plateau_patience`` evaluations (step 0's evaluation counts as the first), and at
``train.total_timesteps`` otherwise: the budget is the cap. The rule reads only the sequence
of evaluation returns, which ``evals.csv`` keeps, so a resumed run — its curve cut back to
the checkpoint it resumes from — continues with the state it had there.
"""

from __future__ import annotations

import csv
from collections.abc import Sequence
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any, Literal

from flockctl.config.schema import TrainConfig

Ended = Literal["plateau", "cap"]


def gained(returns: Sequence[float], patience: int) -> float | None:
    """How much the best of ``returns`` rose over the last ``patience`` evaluations: the best
    of all minus the best up to ``patience`` evaluations before the newest; None while there
    are ``patience`` or fewer."""
    if len(returns) <= patience:
        return None
    return max(returns) - max(returns[: len(returns) - patience])


def plateaued(returns: Sequence[float], patience: int, tolerance: float) -> bool:
    """Whether the evaluations ``returns`` (oldest first) have plateaued: the best gained less
    than ``tolerance`` over the last ``patience`` of them."""
    rise = gained(returns, patience)
    return rise is not None and rise < tolerance


def stops(train: TrainConfig, returns: Sequence[float]) -> bool:
    """Whether ``train``'s rule stops a run after the evaluations ``returns``: never under
    ``until: budget``, once they plateau under ``until: plateau``. The evaluations inside
    ``train.critic_warmup`` judge the actor it started with, so they count as step 0's one."""
    return train.until == "plateau" and plateaued(
        judged(train, returns), train.plateau_patience, train.plateau_tolerance
    )


def judged(train: TrainConfig, returns: Sequence[float]) -> list[float]:
    """The evaluations the rule reads: those inside ``train.critic_warmup`` (one actor, the
    start) merged into step 0's."""
    held = train.critic_warmup // train.eval_every
    if held and len(returns) > 1:
        return [max(returns[: held + 1]), *returns[held + 1 :]]
    return list(returns)


def eval_curve(run: Path) -> list[tuple[int, float]]:
    """(timesteps, mean return) of a run's periodic evaluations so far (``evals.csv``), oldest
    first; empty before the first."""
    path = run / "evals.csv"
    if not path.is_file():
        return []
    with path.open(newline="") as f:
        rows = csv.DictReader(f)
        return [(int(float(r["timesteps"])), float(r["return"])) for r in rows if r.get("return")]


def eval_returns(run: Path) -> list[float]:
    """The mean returns of ``eval_curve``."""
    return [ret for _, ret in eval_curve(run)]


@dataclass(frozen=True)
class Stop:
    """How a training run ended, as ``metrics.json`` records it under ``stop``."""

    until: Literal["budget", "plateau"]
    """The rule in force (``train.until``)."""
    ended: Ended
    """``plateau``: the rule stopped it; ``cap``: it ran to ``train.total_timesteps``."""
    timesteps: int
    """Where it stopped."""
    evaluations: int
    """Periodic evaluations made, step 0's included."""
    gained: float | None
    """The best evaluation's rise over the last ``patience`` evaluations when it stopped
    (None with fewer evaluations than that)."""
    patience: int
    tolerance: float

    @classmethod
    def of(cls, train: TrainConfig, returns: Sequence[float], timesteps: int, ended: Ended) -> Stop:
        """The record of a run that ended (``ended``) at ``timesteps`` after the evaluations
        ``returns``."""
        return cls(
            until=train.until,
            ended=ended,
            timesteps=int(timesteps),
            evaluations=len(returns),
            gained=gained(judged(train, returns), train.plateau_patience),
            patience=train.plateau_patience,
            tolerance=train.plateau_tolerance,
        )

    @classmethod
    def read(cls, record: dict[str, Any] | None, timesteps: int) -> Stop:
        """The record of ``metrics.json``; a run saved before it was written ran to its
        budget (``until: budget``, ended at the cap)."""
        if not record:
            return cls("budget", "cap", int(timesteps), 0, None, 0, 0.0)
        return cls(**{k: record[k] for k in cls.__dataclass_fields__ if k in record})

    def as_dict(self) -> dict[str, Any]:
        """For ``metrics.json``."""
        return asdict(self)

    def describe(self) -> str:
        """E.g. ``plateaued at 2,500,000 timesteps (the best evaluation gained +0.12 < 0.5
        over the last 4)`` or ``ran to the cap, 6,000,000 timesteps (…)``."""
        rise = (
            f"the best evaluation gained {self.gained:+.3g}"
            f" {'<' if self.gained < self.tolerance else '>='} {self.tolerance:g}"
            f" over the last {self.patience}"
            if self.gained is not None and self.patience
            else ""
        )
        if self.ended == "plateau":
            return f"plateaued at {self.timesteps:,} timesteps ({rise})"
        if self.until == "budget":
            return f"ran its budget, {self.timesteps:,} timesteps"
        detail = f" ({rise}: still improving)" if rise else ""
        return f"hit the cap train.total_timesteps at {self.timesteps:,} timesteps{detail}"
