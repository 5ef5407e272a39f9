"""The race for the turntable, from a match's transitions (issue 30): when the robot first held
a turntable block, how long each dynamic cycle took, and its legs.

A dynamic cycle runs from entering Dynamic_DynamicWait to the end of its Place_Retreat; its legs:
`grasp` from leaving DynamicWait (the intercept chosen) to the fingers holding the block (Verify
`held`), `lift` the Retract, `transit` the Place_Transit, `place` Lower, Release and Retreat.
Cycles that did not end in a release are not counted.
"""

from __future__ import annotations

import statistics
from typing import Any


def race(transitions: list[dict]) -> dict[str, Any]:
    """{first_turntable_grasp_s, dynamic_cycle_s_mean, dynamic_legs: [...]}, times in backend
    seconds; None where there is none."""
    legs, current, first = [], None, None
    for r in transitions:
        src, dest, t = r["source"], r["dest"], r["t"]
        if src == "Dynamic_Place_Retreat" and r["trigger"] == "ok" and current is not None:
            c = current
            if all(k in c for k in ("t_go", "t_held", "t_lifted", "t_over", "t_released")):
                legs.append({"t_held": c["t_held"],
                             "grasp_s": round(c["t_held"] - c["t_go"], 3),
                             "lift_s": round(c["t_lifted"] - c["t_held"], 3),
                             "transit_s": round(c["t_over"] - c["t_lifted"], 3),
                             "place_s": round(t - c["t_over"], 3),
                             "cycle_s": round(t - c["t_wait"], 3)})
            current = None
        if dest == "Dynamic_DynamicWait":
            current = {"t_wait": t}
        elif current is None:
            continue
        elif src == "Dynamic_DynamicWait" and dest == "Dynamic_Grasp_Approach":
            current["t_go"] = t
        elif src == "Dynamic_Grasp_Verify" and r["trigger"] == "held":
            current["t_held"] = t
            first = t if first is None else first
        elif src == "Dynamic_Retract" and r["trigger"] == "ok":
            current["t_lifted"] = t
        elif src == "Dynamic_Place_Transit" and r["trigger"] == "ok":
            current["t_over"] = t
        elif src == "Dynamic_Place_Release" and r["trigger"] == "ok":
            current["t_released"] = t
        elif dest == "Recover":
            current = None
    cycles = [leg["cycle_s"] for leg in legs]
    return {"first_turntable_grasp_s": first,
            "dynamic_cycle_s_mean": round(statistics.fmean(cycles), 3) if cycles else None,
            "dynamic_legs": legs}
