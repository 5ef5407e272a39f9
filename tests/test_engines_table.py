"""benchmarks/engines.py's comparison of two evals of the same seeds (PyBullet, MuJoCo)."""

from __future__ import annotations

import importlib.util
from pathlib import Path

_spec = importlib.util.spec_from_file_location(
    "engines_bench", Path(__file__).resolve().parents[1] / "benchmarks" / "engines.py")
engines_bench = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(engines_bench)


def _eval(rows):
    runs = [{"seed": s, "score": score, "stacked": {"static": n - min(n, 8),
                                                   "dynamic": min(n, 8)},
             "error": err, "failure_reasons": [], "stop_reason": "done"}
            for s, score, n, err in rows]
    scores = [r["score"] for r in runs if r["error"] is None]
    return {"runs": runs, "summary": {"mean": sum(scores) / len(scores), "violations": 0,
                                      "crashes": sum(r["error"] is not None for r in runs),
                                      "last_block_s_mean": 140.0}}


def test_seeds_a_block_apart_are_listed_and_small_differences_are_not():
    """A seed with a block fewer, one a block's points apart and a crash are listed; 60 points
    (blocks pressed a millimetre lower) are not."""
    a = _eval([(0, 68000, 12, None), (1, 68000, 12, None), (2, 68000, 12, None),
               (3, 68000, 12, None), (4, 68000, 12, None)])
    b = _eval([(0, 67940, 12, None), (1, 56500, 11, None), (2, 67500, 12, None),
               (3, 0, 0, "RuntimeError: boom"), (4, 68000, 12, None)])
    c = engines_bench.compare(a, b)
    assert [d["seed"] for d in c["differ"]] == [1, 2, 3]
    assert c["differ"][0]["mujoco"]["stacked"] == 11 and c["pybullet"]["n"] == 5
    assert c["mujoco"]["crashes"] == 1
    text = engines_bench.table({("nominal", "blue"): c})
    assert "| nominal | blue | 68,000 |" in text and "1, 2, 3 |" in text
    assert "seed 3: PyBullet 68000" in text and "RuntimeError: boom" in text
