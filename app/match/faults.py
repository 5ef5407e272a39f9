"""The run report's `faults`: each injected fault (the backend's record) matched with what the
controller noticed (`MatchResult.notices`, from `Skills.note`) and what followed.

For each fault: when it was injected, when and by what the controller noticed it (the first
notice of the fault's part at or after the injection), what it did next (the next transition),
when it was back to work, and what it cost: the seconds from the injection to back-to-work,
and, for a fault that acts on one block (tower_bump, grasp_slip, block_nudge), whether that
block was lost (not supported by the tower at the end). What a fault costs in points is the
eval's to say (`eval --faults`: the same seeds without it).

Back to work: the part's own recovery notice (the camera gives fresh frames, the arm is
re-enabled); for a fault with no such notice, the first block released on the tower after the
fault's end.
"""

from __future__ import annotations

from typing import Any

PART = {"camera_freeze": "camera", "camera_blackout": "camera", "turntable_stall": "turntable",
        "tower_bump": "tower", "block_nudge": "block", "grasp_slip": "grasp", "arm_stop": "arm",
        "compute_stall": "clock"}  # fmt: skip
ONE_BLOCK = ("tower_bump", "grasp_slip", "block_nudge")
EPS = 1e-6  # [s]


def _release_after(transitions: list[dict], t: float) -> float | None:
    """[s] the first release on the tower (Place_Release -> Place_Retreat) at or after t."""
    for r in transitions:
        if r["source"].endswith("Place_Release") and r["trigger"] == "ok" and r["t"] >= t - EPS:
            return r["t"]
    return None


def _next_transition(transitions: list[dict], t: float) -> str | None:
    for r in transitions:
        if r["t"] >= t - EPS:
            return f"{r['source']} -> {r['dest']} ({r['trigger']})"
    return None


def fault_report(injected: list[dict], notices: list[dict], transitions: list[dict],
                 tower_blocks: set[str]) -> list[dict[str, Any]]:
    """The report's `faults` list, one entry per scheduled fault (see the module doc);
    `tower_blocks`: the names of the blocks the goal platform supports at the end."""
    out = []
    for rec in injected:
        entry: dict[str, Any] = {k: rec[k] for k in ("spec", "name") if k in rec}
        t0 = rec.get("injected_t")
        entry["injected_t"] = t0
        for key in ("ends_t", "block", "level", "moved_m", "skipped", "enabled_t",
                    "first_request_t"):
            if key in rec:
                entry[key] = rec[key]
        if t0 is None or "skipped" in rec:
            entry.update(noticed_t=None, noticed_by=None, action=None, back_to_work_t=None,
                         cost={"seconds": 0.0, "block_lost": None})
            if t0 is None:
                entry["skipped"] = "its time (or its grasp) never came"
            out.append(entry)
            continue
        part = PART[rec["name"]]
        seen = next((n for n in notices
                     if n["what"] == part and not n["recovered"] and n["t"] >= t0 - EPS), None)
        entry["noticed_t"] = None if seen is None else seen["t"]
        entry["noticed_by"] = None if seen is None else seen["detail"]
        entry["notice_latency_s"] = None if seen is None else round(seen["t"] - t0, 3)
        entry["action"] = None if seen is None else _next_transition(transitions, seen["t"])
        back = None
        if seen is not None:
            back = next((n["t"] for n in notices if n["what"] == part and n["recovered"]
                         and n["t"] >= seen["t"] - EPS), None)
        if back is None:  # the first block placed after the fault's end (and its notice)
            after = max(rec.get("ends_t", t0), seen["t"] if seen is not None else t0)
            back = _release_after(transitions, after)
        entry["back_to_work_t"] = back
        lost = None
        if rec["name"] in ONE_BLOCK and "block" in rec:
            lost = rec["block"] not in tower_blocks
        entry["cost"] = {"seconds": None if back is None else round(back - t0, 3),
                         "block_lost": lost}
        out.append(entry)
    return out
