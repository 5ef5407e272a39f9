"""The eval runner: one row per seed, a crash recorded in its row, the aggregate over the rest."""

from __future__ import annotations

import io

import pytest

import app.match
from app.commands import eval as evaluation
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


def test_reports_writes_each_finished_match_s_report(monkeypatch, tmp_path):
    """With a reports folder each match's whole run report is written there as
    TEAM_seedN.json (a crashed match has none); the rows are as without it."""
    import json

    monkeypatch.setattr(app.match, "play", _fake_report)
    monkeypatch.setattr("sys.stderr", io.StringIO())
    result = evaluation.run(Settings(team="red"), range(0, 3), workers=1, reports=tmp_path)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["red_seed0.json", "red_seed2.json"]
    assert json.loads((tmp_path / "red_seed2.json").read_text()) == _fake_report(
        Settings(team="red", seed=2))
    plain = evaluation.run(Settings(team="red"), range(0, 3), workers=1)
    strip = lambda rows: [{k: v for k, v in r.items() if k != "traceback"} for r in rows]  # noqa: E731
    assert strip(result["runs"]) == strip(plain["runs"])


def _released(t: float) -> dict:
    return {"t": t, "source": "Dynamic_Place_Release", "dest": "Dynamic_Place_Retreat",
            "trigger": "ok"}


def test_a_row_says_why_it_stopped_when_its_last_block_went_and_the_calibration_error():
    """The row keeps the stop reason, the failures, the last released block's time (a stuck
    release does not count) and the calibration error; the aggregate spreads them."""
    stuck = {"t": 70.0, "source": "Dynamic_Place_Release", "dest": "Recover", "trigger": "stuck"}
    reports = [
        {"score": 57000, "stacked": {"static": 4, "dynamic": 7}, "stop_reason": "time is up",
         "transitions": [_released(50.0), _released(60.0), stuck],
         "failures": [{"t": 70.0, "state": "Dynamic_Place_Release", "reason": "did not open"}],
         "calibration": {"ok": True, "error_vs_true": {"translation_mm": 1.0,
                                                        "rotation_deg": 0.1}}},
        {"score": 68000, "stacked": {"static": 4, "dynamic": 8}, "stop_reason": "12 blocks",
         "transitions": [_released(130.0)], "failures": [],
         "calibration": {"ok": True, "error_vs_true": {"translation_mm": 3.0,
                                                        "rotation_deg": 0.3}}},
    ]
    rows = [evaluation.summarize(r) for r in reports]
    assert rows[0]["last_block_s"] == 60.0 and rows[1]["last_block_s"] == 130.0
    assert rows[0]["failures"] == 1 and rows[0]["failure_reasons"] == ["did not open"]
    assert rows[0]["stop_reason"] == "time is up"
    summary = evaluation.aggregate(rows)
    assert summary["last_block_s_mean"] == pytest.approx(95.0)
    assert summary["calibration_mm"] == {"median": 2.0, "p95": 3.0, "max": 3.0}
    assert summary["calibration_deg"]["max"] == pytest.approx(0.3)
    for r, seed in zip(rows, (0, 1)):
        r.update(seed=seed, elapsed_s=100.0, wall_s=10.0)
    text = evaluation.table({"runs": rows, "summary": summary})
    assert "stop: time is up; first failure: did not open" in text  # the short tower says why
    assert "12 blocks" not in text  # a full tower needs no explanation
    assert "last block released at 95.0 s" in text


def test_a_row_names_the_state_each_safety_event_happened_in():
    """A contact is read with what the arm was doing: the state entered last before it (none
    before the first transition)."""
    report = {"score": 68000, "stacked": {"static": 4, "dynamic": 8},
              "transitions": [{"t": 80.0, "source": "Dynamic_DynamicWait",
                               "dest": "Dynamic_Grasp_Approach", "trigger": "intercept"},
                              _released(90.0)],
              "safety": {"violations": 3, "events": [
                  {"t": 10.0, "kind": "floor", "detail": "hand below the floor"},
                  {"t": 85.5, "kind": "contact", "detail": "link 8 touches cube11_dynamic"},
                  {"t": 90.0, "kind": "contact", "detail": "link 9 touches cube11_dynamic"}]}}
    row = evaluation.summarize(report)
    assert [e["state"] for e in row["safety_states"]] == [
        None, "Dynamic_Grasp_Approach", "Dynamic_Place_Retreat"]
    assert row["safety_states"][1]["detail"] == "link 8 touches cube11_dynamic"


def test_a_row_without_transitions_or_calibration_has_none_of_them():
    row = evaluation.summarize({"score": 0, "stacked": {"static": 0, "dynamic": 0}})
    assert row["last_block_s"] is None and row["calibration_error"] is None
    assert row["safety_states"] == []
    summary = evaluation.aggregate([row | {"error": None}])
    assert summary["last_block_s_mean"] is None and "calibration_mm" not in summary


def _row(score, violations, static=4, dynamic=0, error=None, opponent=None, result=None):
    """An eval row as summarize or _crash_row gives it (a crashed one has no safety section)."""
    row = {"score": score, "stacked": {"static": static, "dynamic": dynamic},
           "safety": None if error else {"violations": violations}, "error": error}
    if opponent is not None:
        row.update(opponent={"score": opponent[0], "safety": {"violations": opponent[1]}},
                   result=result)
    return row


def test_the_summary_figures_are_those_of_the_finished_rows():
    """Four finished rows (scores 1000, 4000, 28000, 68000; 2 + 0 + 3 + 0 violations) and one
    crash: mean 25,250, median 16,000 (the middle two's mean), min 1,000 (the crash's 0 is no
    score), max 68,000, 1 crash, 5 violations, 3 rows with all four static blocks."""
    rows = [_row(4000, 2), _row(28000, 0, dynamic=4), _row(1000, 3, static=1),
            _row(68000, 0, dynamic=8), _row(0, None, static=0, error="RuntimeError: boom")]
    summary = evaluation.aggregate(rows)
    assert summary["mean"] == pytest.approx(25250.0)
    assert summary["median"] == pytest.approx(16000.0)
    assert (summary["min"], summary["max"]) == (1000, 68000)
    assert summary["crashes"] == 1
    assert summary["violations"] == 5
    assert summary["all_static"] == 3


def test_the_summary_of_crashes_only_is_zero_and_counts_them():
    """No finished row: every score figure is 0, the crashes are counted."""
    summary = evaluation.aggregate([_row(0, None, error="RuntimeError: a"),
                                    _row(0, None, error="RuntimeError: b")])
    assert (summary["mean"], summary["median"], summary["min"], summary["max"]) == (0, 0, 0, 0)
    assert summary["crashes"] == 2 and summary["violations"] == 0


def test_the_head_to_head_summary_counts_each_result_and_sums_the_opponent_s_violations():
    """Head to head, 2 wins, 1 draw and 1 loss against opponent scores 4000, 6000, 5000, 1000
    with 1 + 0 + 4 + 2 violations: mean 4,000, 7 violations."""
    rows = [_row(5000, 0, opponent=(4000, 1), result="win"),
            _row(6000, 0, opponent=(6000, 0), result="draw"),
            _row(4000, 0, opponent=(5000, 4), result="loss"),
            _row(3000, 0, opponent=(1000, 2), result="win")]
    summary = evaluation.aggregate(rows)
    assert (summary["wins"], summary["draws"], summary["losses"]) == (2, 1, 1)
    assert summary["opponent_mean"] == pytest.approx(4000.0)
    assert summary["opponent_violations"] == 7


SHORT_MATCH_S = 0.5  # [s] backend time: the controller barely starts


def _short(**opponent) -> Settings:
    s = Settings(seed=0)
    s.match.duration_s = SHORT_MATCH_S
    s.sim.charge_compute = False
    for k, v in opponent.items():
        setattr(s.opponent, k, v)
    return s


@pytest.mark.timeout(60)
def test_the_eval_counts_the_contacts_its_real_matches_made(monkeypatch):
    """Two real short matches, each with a block the test rests against our robot's base (one
    lasting contact): each row's safety says 1, the summary 2; head to head with a block
    against each base, the opponent's 2 as well, and two draws at 0 - 0."""
    from sim_set_up import touching_bases

    monkeypatch.setattr("sys.stderr", io.StringIO())  # the progress lines
    touching_bases(monkeypatch, {"blue": "cube3_static"})
    result = evaluation.run(_short(), range(2), workers=1)
    assert [r["safety"]["counts"]["contact"] for r in result["runs"]] == [1, 1], result["runs"]
    assert [r["safety"]["violations"] for r in result["runs"]] == [1, 1], result["runs"]
    assert result["summary"]["violations"] == 2 and result["summary"]["crashes"] == 0
    touching_bases(monkeypatch, {"blue": "cube3_static", "red": "cube7_static"})
    duel = evaluation.run(_short(strategy="seed"), range(2), workers=1)
    summary = duel["summary"]
    assert [r["opponent"]["safety"]["violations"] for r in duel["runs"]] == [1, 1], duel["runs"]
    assert (summary["violations"], summary["opponent_violations"]) == (2, 2), summary
    assert (summary["wins"], summary["draws"], summary["losses"]) == (0, 2, 0), summary


def test_a_row_is_the_report_s_figures_and_its_diagnosis_exactly():
    """summarize keeps each summary key, the realism profile, perception, the opponent's five
    figures and the result, the diagnosis, and no error."""
    opponent = {"team": "red", "strategy": "seed", "score": 4000,
                "stacked": {"static": 4, "dynamic": 0}, "safety": {"violations": 1},
                "charged_s": 3.0}
    report = {"seed": 7, "team": "blue", "strategy": "tower", "score": 5000,
              "stacked": {"static": 4, "dynamic": 1}, "elapsed_s": 240.0, "wall_s": 90.0,
              "safety": {"violations": 2, "events": []}, "realism": {"profile": "hardware"},
              "perception": {"position_error_mm": {"median": 1.0}}, "opponent": opponent,
              "result": "win", "stop_reason": "time is up", "extra": "not kept"}
    assert evaluation.summarize(report) == {
        "seed": 7, "team": "blue", "strategy": "tower", "score": 5000,
        "stacked": {"static": 4, "dynamic": 1}, "elapsed_s": 240.0, "wall_s": 90.0,
        "safety": {"violations": 2, "events": []}, "profile": "hardware",
        "perception": {"position_error_mm": {"median": 1.0}},
        "opponent": {k: opponent[k] for k in ("team", "strategy", "score", "stacked", "safety")},
        "result": "win", "stop_reason": "time is up", "failures": 0, "failure_reasons": [],
        "last_block_s": None, "recoveries": 0, "calibration_error": None, "safety_states": [],
        "error": None}
    plain = evaluation.summarize({"score": 0})
    assert plain["profile"] == "nominal" and plain["perception"] is None
    assert "opponent" not in plain and "result" not in plain and "faults" not in plain
    faults = [{"kind": "nudge", "t": 30.0}]
    assert evaluation.summarize({"score": 0, "faults": faults})["faults"] == faults
    assert evaluation.summarize({"score": 0, "realism": None})["profile"] == "nominal"


def test_a_row_keeps_the_first_failures_and_safety_states_and_the_last_release():
    """Seven failures and seven safety events: the count of all, the first FAILURES_KEPT
    reasons and states; the last released block is the latest Release left with ok, from
    either phase, not a Release left otherwise nor another state left with ok."""
    n = evaluation.FAILURES_KEPT + 2
    transitions = [{"t": 10.0, "source": "Static_Place_Release", "dest": "Static_Place_Retreat",
                    "trigger": "ok"},
                   {"t": 20.0, "source": "Static_Place_Releasing", "dest": "Static_Scan",
                    "trigger": "ok"},
                   {"t": 30.0, "source": "Dynamic_Place_Release", "dest": "Recover",
                    "trigger": "fail"},
                   {"t": 40.0, "dest": "Static_Scan", "trigger": "ok"}]
    report = {"score": 1, "transitions": transitions,
              "failures": [{"reason": f"r{i}"} for i in range(n)],
              "safety": {"events": [{"t": 5.0 * i, "kind": "contact"} for i in range(n)]}}
    row = evaluation.summarize(report)
    assert row["failures"] == n
    assert row["failure_reasons"] == [f"r{i}" for i in range(evaluation.FAILURES_KEPT)]
    assert row["last_block_s"] == 10.0
    assert row["recoveries"] == 1  # the transitions into Recover
    assert [e["state"] for e in row["safety_states"]] == [
        None, None, "Static_Place_Retreat", "Static_Place_Retreat", "Static_Scan"]
    assert [e["t"] for e in row["safety_states"]] == [0.0, 5.0, 10.0, 15.0, 20.0]
    assert evaluation.summarize({"score": 1, "safety": {"events": [{"kind": "floor"}]},
                                 "transitions": transitions})["safety_states"] == [
        {"kind": "floor", "state": None}]  # no time: no state


def test_the_spread_is_the_median_the_95th_percentile_by_rank_and_the_max():
    """Of 1..40 (in any order): median 20.5, p95 the 38th value, max 40; of one value, that
    value thrice; of none, None."""
    values = list(range(40, 0, -1))
    assert evaluation._spread(values) == {"median": 20.5, "p95": 38, "max": 40}
    assert evaluation._spread(list(range(1, 21))) == {"median": 10.5, "p95": 19, "max": 20}
    assert evaluation._spread([3.0]) == {"median": 3.0, "p95": 3.0, "max": 3.0}
    assert evaluation._spread([]) is None


def test_timing_and_calibration_skip_the_rows_without_them():
    """The mean time to the last block over the rows that have one; the calibration spread
    over the rows with an error (a row without, or with None, is left out)."""
    rows = [{"last_block_s": 100.0, "calibration_error": {"translation_mm": 1.0,
                                                          "rotation_deg": 0.2}},
            {"last_block_s": None, "calibration_error": None},
            {"last_block_s": 50.0},
            {"calibration_error": {"translation_mm": 5.0, "rotation_deg": 0.4}}]
    out = evaluation._timing_and_calibration(rows)
    assert out == {"last_block_s_mean": 75.0,
                   "calibration_mm": {"median": 3.0, "p95": 5.0, "max": 5.0},
                   "calibration_deg": {"median": pytest.approx(0.3), "p95": 0.4, "max": 0.4}}
    assert evaluation._timing_and_calibration([{}]) == {"last_block_s_mean": None}


def test_a_missing_count_in_a_row_or_an_opponent_s_safety_counts_as_none():
    """A row whose stacked has no static count is not all-static (the other one is); an
    opponent's safety without a violations entry adds none."""
    rows = [_row(5000, 1, opponent=(4000, 0), result="win"),
            _row(1000, 0, opponent=(3000, 2), result="loss")]
    rows[0]["stacked"] = {"dynamic": 3}
    rows[1]["opponent"]["safety"] = {"monitor": "unavailable"}
    summary = evaluation.aggregate(rows)
    assert summary["all_static"] == 1 and summary["opponent_violations"] == 0, summary
