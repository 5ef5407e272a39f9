"""`python -m app eval --seeds A:B --profile hardware --ablate`: what each effect costs.

The same seeds are played in the nominal arena, with each realism effect alone (its fields at
the given settings' values, every other field nominal) and with all of them together (the given
settings). Effects whose fields are nominal in the given settings are left out. The table: mean
score, its change against nominal, safety violations, crashes, and the perception position
error: the median over the matches of each match's median and of each match's p95.
"""

from __future__ import annotations

import statistics
from pathlib import Path
from typing import Any, Callable

from app.commands import eval as evaluation
from settings.model import Settings
from settings.realism import RealismSettings, profile_values

# effect -> the realism fields that make it (the table's rows, in this order)
EFFECTS: dict[str, tuple[str, ...]] = {
    "camera_mount": ("camera_translation_error", "camera_rotation_error_deg",
                     "camera_error_spread"),
    "image_noise": ("image_noise_sigma",),
    "motion_blur": ("motion_blur", "exposure_s"),
    "frame_latency": ("frame_latency_s",),
    "frame_drops": ("frame_drop_rate",),
    "false_tags": ("false_tag_rate",),
    "tag_mount": ("tag_mount_error_mm", "tag_mount_error_deg"),
    "platform_heights": ("platform_height_error",),
    "turntable_speed": ("turntable_speed_range", "turntable_speed_wobble"),
    "turntable_torque": ("turntable_max_torque",),
    "joint_offsets": ("joint_offset_sigma",),
    "finger_noise": ("finger_width_noise",),
    "finger_friction": ("finger_friction",),
    "compute": ("compute_factor",),
    "lens": ("lens_distortion",),
    "intrinsics": ("focal_length_error", "principal_point_error"),
}


class AblationError(ValueError):
    """Nothing to ablate: every realism field is nominal."""


def variants(settings: Settings) -> dict[str, Settings]:
    """nominal, each effect whose fields differ from nominal alone, and all (the settings)."""
    given = settings.realism
    nominal = profile_values("nominal", settings.team)
    out = {"nominal": _with(settings, nominal)}
    for effect, fields in EFFECTS.items():
        values = {f: getattr(given, f) for f in fields}
        if all(values[f] == nominal[f] for f in fields):
            continue
        out[effect] = _with(settings, {**nominal, **values})
    if len(out) == 1:
        raise AblationError("--ablate: every realism field is nominal; give --profile hardware "
                            "or set realism.* fields to ablate")
    out["all"] = settings
    return out


def _with(settings: Settings, values: dict[str, Any]) -> Settings:
    realism = RealismSettings(profile="nominal", **values)
    return settings.model_copy(update={"realism": realism})


def run(settings: Settings, seeds: range, workers: int,
        worker: Callable[[str, int], dict[str, Any]] | None = None,
        reports: Path | None = None) -> dict[str, Any]:
    """Every variant's eval over the same seeds; returns {"variants": {name: eval JSON},
    "table": [one row per variant]}. With `reports` (an existing folder), each match's run
    report goes to its variant's subfolder there (REPORTS/VARIANT/TEAM_seedN.json): the
    variants play the same seeds.

    Interrupted (Ctrl-C, SIGTERM): the variants played so far, the last one's eval with its
    finished rows (itself `interrupted`), `interrupted` true and the `cancelled` variants (not
    played, or stopped before any match finished)."""
    results: dict[str, dict[str, Any]] = {}
    planned = variants(settings)
    interrupted = False
    for name, s in planned.items():
        kwargs: dict[str, Any] = {} if worker is None else {"worker": worker}
        if reports is not None:
            kwargs["reports"] = reports / name
            kwargs["reports"].mkdir(exist_ok=True)
        try:
            results[name] = evaluation.run(s, seeds, workers, **kwargs)
        except KeyboardInterrupt:  # outside the eval's matches: this variant has no rows
            if not results:
                raise
            interrupted = True
            break
        if results[name].get("interrupted"):  # the eval kept its rows; the rest is not played
            interrupted = True
            break
    out = {"team": settings.team, "strategy": settings.strategy.name,
           "profile": settings.realism.profile, "seeds": [seeds.start, seeds.stop],
           "variants": results, "table": rows(results)}
    if interrupted:
        out["interrupted"] = True
        out["cancelled"] = [name for name in planned if name not in results]
    return out


def rows(results: dict[str, dict[str, Any]]) -> list[dict[str, Any]]:
    base = results["nominal"]["summary"]["mean"]
    out = []
    for name, res in results.items():
        s = res["summary"]
        med, p95 = [], []
        for r in res["runs"]:
            pos = (r.get("perception") or {}).get("position_error_mm") or {}
            if pos.get("median") is not None:
                med.append(pos["median"])
                p95.append(pos["p95"])
        out.append({
            "effect": name, "mean": s["mean"], "change": s["mean"] - base,
            "violations": s["violations"], "crashes": s["crashes"],
            "position_error_mm_median": statistics.median(med) if med else None,
            "position_error_mm_p95": statistics.median(p95) if p95 else None,
        })
    return out


def table(result: dict[str, Any]) -> str:
    """The ablation as a Markdown table."""
    lines = [f"{result['strategy']}, {result['team']}, seeds {result['seeds'][0]}:"
             f"{result['seeds'][1]}, profile {result['profile']}", "",
             "| effect | mean score | change vs nominal | violations | crashes "
             "| position error median [mm] | p95 [mm] |",
             "|---|---:|---:|---:|---:|---:|---:|"]
    for r in result["table"]:
        lines.append(f"| {r['effect']} | {r['mean']:.0f} | {r['change']:+.0f} | "
                     f"{r['violations']} | {r['crashes']} | {_mm(r['position_error_mm_median'])} "
                     f"| {_mm(r['position_error_mm_p95'])} |")
    if result.get("interrupted"):
        lines += ["", f"interrupted: the last row counts its finished matches only; not "
                  f"played: {', '.join(result['cancelled']) or '-'}"]
    return "\n".join(lines)


def _mm(v) -> str:
    return "-" if v is None else f"{v:.1f}"
