"""`python -m app calibrate`: the camera mount's self-calibration alone, before a match.

The same routine the match runs in its Calibrate state (states.calibration), on either
backend: views of the team's static blocks from several wrist yaws and tilts, the hand-eye
estimate from them. It writes the estimate as a settings file (`[calibration]` translation and
rotation relative to the believed mount) that a match reads with `--config`, and prints the
estimate, its residual and how many views it used. In simulation it also prints the error
against the true mount, computed here from the simulator, never by the controller.
"""

from __future__ import annotations

from typing import Any

from app.perception.handeye import correction_of, mount_error, rpy_deg
from settings.model import CalibrationSettings, Settings


def calibrate(settings: Settings) -> dict[str, Any]:
    """Run the calibration on the settings' backend; returns what it found (see `summary`)."""
    from app import backends
    from app.match.safety import SafeRobot
    from app.match.wiring import limits
    from app.perception import Perception
    from states.calibration import run_calibration
    from states.skills import Skills
    from states.strategies import get_strategy

    strategy = get_strategy(settings.strategy.name)(settings)
    cs = settings.calibration
    with backends.load(settings.backend).open(settings) as session:
        parts = session.robots[settings.team]
        perception = Perception.from_settings(settings, believed=parts.T_ee_camera)
        session.start()
        robot = SafeRobot(parts.robot, limits(settings), settings.safety.floor_z,
                          settings.safety.joint_margin)
        skills = Skills(robot, perception, settings.robot, settings.safety, settings.tolerances)
        t0 = skills.time()
        est, views, error = run_calibration(skills, settings, strategy.safe_pose(),
                                            t0 + cs.budget_s)
        out: dict[str, Any] = {"views": views, "time_s": round(skills.time() - t0, 2),
                               "error": error or None}
        if est is not None:
            t, w = correction_of(est.T_ee_camera, perception.T_ee_camera_believed)
            out.update(estimate=est, translation=[float(v) for v in t],
                       rotation_deg=[float(v) for v in w])
            if parts.T_ee_camera_true is not None:
                mm, deg = mount_error(est.T_ee_camera, parts.T_ee_camera_true)
                out["error_vs_true"] = {"translation_mm": mm, "rotation_deg": deg}
        return out


def summary(result: dict[str, Any]) -> str:
    """The lines printed: the estimate, its residual and views (and the error in simulation)."""
    if "estimate" not in result:
        return f"calibration failed after {result['views']} views: {result['error']}"
    est = result["estimate"]
    t = est.T_ee_camera[:3, 3]
    lines = [
        f"camera mount (TCP frame): x {t[0]:+.4f} y {t[1]:+.4f} z {t[2]:+.4f} m, "
        f"rpy {', '.join(f'{a:+.2f}' for a in rpy_deg(est.T_ee_camera[:3, :3]))} deg",
        f"correction to the believed mount: "
        f"{', '.join(f'{1000 * v:+.1f}' for v in result['translation'])} mm, "
        f"{', '.join(f'{v:+.2f}' for v in result['rotation_deg'])} deg",
        f"residual {est.residual_px:.2f} px RMS over {est.tags} tags, {est.views} views "
        f"({est.dropped} tags dropped), translation 1-sigma {est.std_mm:.2f} mm, "
        f"{result['time_s']:.1f} s",
        "joint encoder offsets fitted (measured - true, joints 2-6): "
        + (", ".join(f"{v:+.2f}" for v in est.joint_offsets_mrad[1:6]) + " mrad"
           if any(est.joint_offsets_mrad) else "none"),
        f"focal length over the published one: {est.focal_correction:+.2%}",
    ]
    if "error_vs_true" in result:
        e = result["error_vs_true"]
        lines.append(f"simulation only: error against the true mount "
                     f"{e['translation_mm']:.2f} mm, {e['rotation_deg']:.3f} deg")
    return "\n".join(lines)


def settings_toml(result: dict[str, Any], settings: Settings) -> str:
    """The settings file a match reads with --config: the `[calibration]` correction.
    Raises ValueError (pydantic's) when the correction is outside the settings' ranges."""
    est = result["estimate"]
    CalibrationSettings(translation=result["translation"], rotation_deg=result["rotation_deg"],
                        focal_correction=est.focal_correction)
    fmt = lambda v: "[" + ", ".join(f"{x:.6f}" for x in v) + "]"  # noqa: E731
    return (
        f"# written by `python -m app calibrate --team {settings.team}` "
        f"({settings.backend}): residual {est.residual_px:.2f} px, {est.views} views\n"
        "[calibration]\n"
        f"translation = {fmt(result['translation'])}  # [m] TCP x, y, z\n"
        f"rotation_deg = {fmt(result['rotation_deg'])}  # [deg] about TCP x, y, z\n"
        f"focal_correction = {est.focal_correction:.6f}  # [1] focal lengths / published - 1\n"
    )
