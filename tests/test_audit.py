"""Reward audit: the paper's reward ranks loitering first, delivery ranks straight arrival first."""

from __future__ import annotations

from typing import Any

import pytest

from flockctl.baselines.audit import AuditRow, audit
from flockctl.config import load_config


def _by_name(preset: str) -> dict[str, AuditRow]:
    cfg = load_config(None, [f"reward={preset}", "audit.episodes=4"])
    return {row.strategy: row for row in audit(cfg)}


def test_paper_reward_prefers_loitering() -> None:
    rows = _by_name("paper")
    assert rows["loiter"].mean_return > rows["straight"].mean_return
    assert rows["straight"].arrival == pytest.approx(1.0)
    assert rows["loiter"].arrival == pytest.approx(1.0)
    assert rows["loiter"].steps > rows["straight"].steps


def test_delivery_reward_prefers_straight_arrival() -> None:
    rows = _by_name("delivery")
    ret = {k: r.mean_return for k, r in rows.items()}
    assert ret["straight"] > ret["loiter"] > ret["never"]
    assert rows["never"].arrival == 0.0


def test_cli_audit_prints_every_strategy(cli: Any) -> None:
    result = cli("reward", "audit", "audit.episodes=2", "reward=paper")
    assert result.code == 0, result.output
    for name in ("straight", "loiter", "never", "preset paper"):
        assert name in result.output
