"""The eval runner: one row per seed, a crash recorded in its row, the aggregate over the rest."""

from __future__ import annotations

import io

import pytest

import app.match
from app import eval as evaluation
from settings.model import Settings


def _fake_report(settings: Settings) -> dict:
    """Test double of app.match.play's report (no simulator): score 1000 x seed."""
    if settings.seed == 1:
        raise RuntimeError("the arm fell off")
    return {"seed": settings.seed, "team": settings.team, "strategy": settings.strategy.name,
            "score": 1000 * settings.seed, "stacked": {"static": 4, "dynamic": settings.seed},
            "elapsed_s": 100.0, "wall_s": 10.0, "safety": {"violations": settings.seed % 2}}


def test_a_crash_is_recorded_in_its_row_and_the_other_matches_go_on(monkeypatch):
    """Seed 1 raises: its row carries the error, seeds 0, 2, 3 still run and are aggregated."""
    monkeypatch.setattr(app.match, "play", _fake_report)
    monkeypatch.setattr("sys.stderr", io.StringIO())  # the progress lines
    result = evaluation.run(Settings(team="red"), range(0, 4), workers=1)
    rows = {r["seed"]: r for r in result["runs"]}
    assert list(rows) == [0, 1, 2, 3]
    assert rows[1]["error"] == "RuntimeError: the arm fell off" and rows[1]["score"] == 0
    assert "Traceback" in rows[1]["traceback"]
    assert all(rows[s]["error"] is None for s in (0, 2, 3))
    summary = result["summary"]
    assert summary["crashes"] == 1
    assert summary["mean"] == pytest.approx((0 + 2000 + 3000) / 3)
    assert (summary["min"], summary["max"]) == (0, 3000)
    assert summary["violations"] == 1  # seed 3's one; the crashed row has no safety section
    assert "RuntimeError" in evaluation.table(result)
