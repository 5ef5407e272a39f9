"""The tournament: each (seed, blue, red) played once, seen from both sides in the pairs."""

from __future__ import annotations

import io
import json

import pytest

from app import cli
from app.commands import tournament
from settings.model import Settings

POINTS = {"seed": 36500, "tower": 50000}  # fake scores per strategy


def _fake_match(settings_json: str, seed: int, blue: str, red: str) -> dict:
    """A match without a simulator: each strategy scores POINTS (red +seed in self-play),
    seed 1 of tower vs seed crashes."""
    if (seed, blue, red) == (1, "tower", "seed"):
        return {"seed": seed, "blue": tournament._side(blue, 0, None, None),
                "red": tournament._side(red, 0, None, None), "result": None,
                "elapsed_s": None, "wall_s": 1.0, "error": "RuntimeError: boom"}
    b, r = POINTS[blue], POINTS[red] + (seed if blue == red else 0)
    result = "win" if b > r else "loss" if b < r else "draw"
    stacked = {"static": 4, "dynamic": 1}
    safety = {"violations": 0, "counts": {"robot": 0}}
    return {"seed": seed, "blue": tournament._side(blue, b, stacked, safety),
            "red": tournament._side(red, r, stacked, safety), "result": result,
            "elapsed_s": 240.0, "wall_s": 60.0, "error": None}


def test_pairs_see_every_match_from_both_sides():
    """Two strategies, 3 seeds: 12 matches, 4 ordered pairs of 6 sides each; results flip with
    the side; the crashed match counts in matches and crashes, not in the means."""
    out = tournament.run(Settings(), ["seed", "tower"], range(3), 1, worker=_fake_match,
                         stream=io.StringIO())
    assert len(out["runs"]) == 12
    pairs = {(p["ours"], p["theirs"]): p for p in out["pairs"]}
    assert list(pairs) == [("seed", "seed"), ("seed", "tower"), ("tower", "seed"),
                           ("tower", "tower")]
    assert all(p["matches"] == 6 for p in pairs.values())
    ts, st = pairs[("tower", "seed")], pairs[("seed", "tower")]
    assert (ts["wins"], ts["draws"], ts["losses"], ts["crashes"]) == (5, 0, 0, 1)
    assert (st["wins"], st["draws"], st["losses"], st["crashes"]) == (0, 0, 5, 1)
    assert ts["our_mean"] == st["their_mean"] == 50000
    self_play = pairs[("seed", "seed")]
    # red scores +seed: blue wins none, loses seeds 1 and 2, draws seed 0; seen from both sides
    assert (self_play["wins"], self_play["draws"], self_play["losses"]) == (2, 2, 2)
    assert self_play["our_mean"] == pytest.approx(36500 + 0.5)


def test_tournament_command_writes_the_json(monkeypatch, tmp_path):
    """`python -m app tournament` prints the table and writes strategies, pairs and runs."""
    import app.match

    def play(settings):  # app.match.play's report of the match _fake_match describes
        row = _fake_match("", settings.seed, settings.strategy.name, settings.opponent.strategy)
        if row["error"]:
            raise RuntimeError("boom")
        side = lambda s: {"score": s["score"], "stacked": s["stacked"],  # noqa: E731
                          "safety": {"violations": s["violations"], "counts": s["counts"]}}
        return {**side(row["blue"]), "opponent": side(row["red"]), "result": row["result"],
                "elapsed_s": row["elapsed_s"], "wall_s": row["wall_s"]}

    monkeypatch.setattr(app.match, "play", play)
    monkeypatch.setattr("sys.stderr", io.StringIO())  # the progress lines
    out = tmp_path / "t.json"
    assert cli.main(["tournament", "--strategies", "seed,tower", "--seeds", "0:2",
                     "--out", str(out)]) == 0
    data = json.loads(out.read_text())
    assert data["strategies"] == ["seed", "tower"]
    assert {k for k in data} == {"strategies", "pairs", "runs"}
    assert len(data["pairs"]) == 4 and len(data["runs"]) == 8


def _run(seed, blue, red, result, error=None):
    """A tournament row: `blue` and `red` are (strategy, score, dynamic, violations, robot
    contacts); a crashed row's sides are as _play_match leaves them."""
    def side(strategy, score, dynamic, violations, robot):
        if error:
            return tournament._side(strategy, 0, None, None)
        return tournament._side(strategy, score, {"static": 4, "dynamic": dynamic},
                                {"violations": violations, "counts": {"robot": robot}})

    return {"seed": seed, "blue": side(*blue), "red": side(*red), "result": result,
            "elapsed_s": 240.0, "wall_s": 1.0, "error": error}


def test_pair_figures_count_each_side_s_violations_results_and_contacts():
    """Five matches with known figures; each ordered pair's counts and means are those of the
    sides it played, from its own side, crashes counted apart."""
    runs = [
        _run(0, ("tower", 50000, 4, 1, 0), ("seed", 30000, 2, 2, 1), "win"),
        _run(0, ("seed", 40000, 3, 0, 2), ("tower", 40000, 1, 4, 0), "draw"),
        _run(1, ("tower", 10000, 0, 3, 0), ("seed", 20000, 1, 0, 0), "loss"),
        _run(1, ("seed", 0, 0, 0, 0), ("tower", 0, 0, 0, 0), None, error="RuntimeError: boom"),
        _run(2, ("seed", 1000, 0, 5, 1), ("seed", 2000, 1, 6, 1), "loss"),
    ]
    pairs = {(p["ours"], p["theirs"]): p for p in tournament.pairs(["seed", "tower"], runs)}
    ts = pairs[("tower", "seed")]  # runs 0-3 from tower's side
    assert (ts["matches"], ts["crashes"]) == (4, 1)
    assert (ts["wins"], ts["draws"], ts["losses"]) == (1, 1, 1)
    assert (ts["our_violations"], ts["their_violations"]) == (1 + 4 + 3, 2 + 0 + 0)
    assert ts["robot_contacts"] == 1 + 2 + 0
    assert ts["our_mean"] == pytest.approx((50000 + 40000 + 10000) / 3)
    assert ts["their_mean"] == pytest.approx((30000 + 40000 + 20000) / 3)
    assert ts["our_dynamic_mean"] == pytest.approx((4 + 1 + 0) / 3)
    assert ts["their_dynamic_mean"] == pytest.approx((2 + 3 + 1) / 3)
    st = pairs[("seed", "tower")]  # the same matches from seed's side
    assert (st["matches"], st["crashes"]) == (4, 1)
    assert (st["wins"], st["draws"], st["losses"]) == (1, 1, 1)
    assert (st["our_violations"], st["their_violations"]) == (2, 8)
    assert st["robot_contacts"] == 3
    assert st["our_mean"] == pytest.approx(30000) and st["their_mean"] == pytest.approx(100000 / 3)
    ss = pairs[("seed", "seed")]  # self-play: run 4 once from each side
    assert (ss["matches"], ss["crashes"]) == (2, 0)
    assert (ss["wins"], ss["draws"], ss["losses"]) == (1, 0, 1)
    assert (ss["our_violations"], ss["their_violations"]) == (11, 11)
    assert ss["robot_contacts"] == 2 * (1 + 1)
    assert ss["our_mean"] == ss["their_mean"] == pytest.approx(1500)
    tt = pairs[("tower", "tower")]  # never played
    assert (tt["matches"], tt["wins"], tt["our_violations"], tt["our_mean"]) == (0, 0, 0, 0.0)
    viol = {line.split()[0] + " " + line.split()[1]: int(line.split()[-2])
            for line in tournament.table({"pairs": list(pairs.values())}).splitlines()[1:]}
    assert viol == {"seed seed": 22, "seed tower": 10, "tower seed": 10, "tower tower": 0}


@pytest.mark.timeout(60)
def test_the_pairs_count_the_contacts_of_real_matches_on_the_side_that_made_them(monkeypatch):
    """Two real short matches (tower against seed and seed against tower), a block the test
    rests against blue's base in each: every blue side has 1 violation, every red side 0, and
    each pair sees 1 of its own and 1 of the other's; both draws at 0 - 0."""
    from sim_set_up import touching_bases

    touching_bases(monkeypatch, {"blue": "cube3_static"})
    s = Settings(seed=0)
    s.match.duration_s = 0.5
    s.sim.charge_compute = False
    out = tournament.run(s, ["seed", "tower"], range(1), 1, stream=io.StringIO())
    played = [r for r in out["runs"] if r["blue"]["strategy"] != r["red"]["strategy"]]
    assert len(played) == 2 and all(r["error"] is None for r in out["runs"]), out["runs"]
    assert [(r["blue"]["violations"], r["red"]["violations"]) for r in out["runs"]] == [
        (1, 0)] * 4, out["runs"]
    assert all(r["blue"]["counts"]["contact"] == 1 for r in out["runs"]), out["runs"]
    pairs = {(p["ours"], p["theirs"]): p for p in out["pairs"]}
    for key in (("seed", "tower"), ("tower", "seed")):
        p = pairs[key]
        assert (p["matches"], p["our_violations"], p["their_violations"]) == (2, 1, 1), p
        assert (p["wins"], p["draws"], p["losses"]) == (0, 2, 0), p
    for key in (("seed", "seed"), ("tower", "tower")):  # one match, seen from both sides
        assert (pairs[key]["our_violations"], pairs[key]["their_violations"]) == (1, 1)


def test_the_table_has_one_line_per_pair_under_its_header():
    """The terminal table: the header, then each pair's figures in its columns (means to the
    point, dynamic means to two decimals, `viol` both sides' violations)."""
    pair = {"ours": "tower", "theirs": "seed", "matches": 4, "our_mean": 41234.4,
            "their_mean": 30000.6, "wins": 2, "draws": 1, "losses": 1, "our_dynamic_mean": 1.234,
            "their_dynamic_mean": 0.5, "our_violations": 3, "their_violations": 2, "crashes": 1}
    race = {"our_first_turntable_grasp_s": 41.25, "our_dynamic_cycle_s": 9.84}
    assert tournament.table({"pairs": [pair, pair | {"ours": "seed"} | race]}).splitlines() == [
        "ours          theirs        matches  our mean their mean   W   D   L our dyn their dyn "
        "1st grasp cycle s  viol crash",
        "tower         seed                4     41234      30001   2   1   1    1.23      0.50 "
        "        -       -     5     1",
        "seed          seed                4     41234      30001   2   1   1    1.23      0.50 "
        "     41.2     9.8     5     1"]


def test_a_side_is_its_strategy_score_stacked_and_safety_figures():
    """_side keeps the strategy, score and stacked, and of the safety section the violations
    and the counts (None without one)."""
    safety = {"violations": 3, "counts": {"robot": 1}, "events": ["kept out"]}
    race = {"first_turntable_grasp_s": 41.2, "dynamic_cycle_s_mean": 9.8, "dynamic_legs": []}
    assert tournament._side("tower", 5000, {"static": 4}, safety, race) == {
        "strategy": "tower", "score": 5000, "stacked": {"static": 4}, "violations": 3,
        "counts": {"robot": 1}, "first_turntable_grasp_s": 41.2, "dynamic_cycle_s_mean": 9.8}
    assert tournament._side("seed", 0, None, None) == {
        "strategy": "seed", "score": 0, "stacked": None, "violations": None, "counts": None,
        "first_turntable_grasp_s": None, "dynamic_cycle_s_mean": None}


def test_each_match_is_seen_from_both_sides_with_the_result_flipped():
    """_views: blue's view with the result, red's with it flipped (a draw stays one; a crashed
    match has none on either side)."""
    blue, red = {"strategy": "a"}, {"strategy": "b"}
    for result, flipped in (("win", "loss"), ("loss", "win"), ("draw", "draw"), (None, None)):
        assert tournament._views({"blue": blue, "red": red, "result": result}) == [
            (blue, red, result), (red, blue, flipped)]


def test_pairs_mean_each_side_s_race_figures_over_the_matches_that_have_them():
    """The first turntable grasp and the dynamic cycle: each pair's mean (to 0.01 s) over its
    side's finished matches that have one, None when none has; a side's counts without a
    robot entry count no robot contact."""
    def run(seed, ours, theirs):
        return {"seed": seed, "result": "draw", "error": None,
                "blue": tournament._side("tower", 0, {"static": 4, "dynamic": 0},
                                         {"violations": 0, "counts": {}}, ours),
                "red": tournament._side("seed", 0, {"static": 4, "dynamic": 0},
                                        {"violations": 0, "counts": {"contact": 2}}, theirs)}

    runs = [run(0, {"first_turntable_grasp_s": 40.0, "dynamic_cycle_s_mean": 10.0}, None),
            run(1, {"first_turntable_grasp_s": 50.333}, {"dynamic_cycle_s_mean": 12.0}),
            run(2, None, None)]
    pairs = {(p["ours"], p["theirs"]): p for p in tournament.pairs(["seed", "tower"], runs)}
    ts, st = pairs[("tower", "seed")], pairs[("seed", "tower")]
    assert (ts["our_first_turntable_grasp_s"], ts["their_first_turntable_grasp_s"]) == (
        45.17, None)
    assert (ts["our_dynamic_cycle_s"], ts["their_dynamic_cycle_s"]) == (10.0, 12.0)
    assert (st["our_first_turntable_grasp_s"], st["their_first_turntable_grasp_s"]) == (
        None, 45.17)
    assert (st["our_dynamic_cycle_s"], st["their_dynamic_cycle_s"]) == (12.0, 10.0)
    assert ts["robot_contacts"] == st["robot_contacts"] == 0


def test_an_interrupted_tournament_s_table_says_how_many_matches_were_played():
    """The table of an interrupted tournament ends with the matches played and cancelled."""
    text = tournament.table({"pairs": [], "runs": [{}] * 3, "cancelled": [{}] * 5,
                             "interrupted": True})
    assert text.splitlines()[-1] == "interrupted: 3 matches played, 5 cancelled"
    assert "interrupted" not in tournament.table({"pairs": [], "runs": []})
