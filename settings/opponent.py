"""The opponent's own settings, head to head (DESIGN section 4, two robots).

The other team's controller has settings of its own - defaults, then `opponent.config` (a TOML
file), then `opponent.overrides` (dotted.key=value) - for everything a team chooses: its
strategy, limits, offsets, tolerances, safety margins, camera and its calibration. What belongs
to the world is ours for both, whatever its sources say: the seed, the backend, the match
clock, the arena, the simulator's physics and realism. The environment (`APP_*`) configures
our side only.
"""

from __future__ import annotations

from settings.loader import SettingsError, load_settings
from settings.model import Settings
from settings.realism import profile_values

# realism fields whose profile value depends on the team (each robot's own camera mount)
TEAM_REALISM = ("camera_translation_error",)

OTHER_TEAM = {"blue": "red", "red": "blue"}
# Top-level groups each team sets for itself; every other top-level field is the world's.
# calibration: its own camera mount, as its controller knows it, and its own self-calibration.
PER_ROBOT = ("team", "robot", "offsets", "tolerances", "strategy", "safety", "calibration",
             "opponent")
# sim fields that are the robot's own camera; the rest of sim is the world's physics.
PER_ROBOT_SIM = ("camera_width", "camera_height", "camera_hfov_deg")


def opponent_settings(settings: Settings) -> Settings | None:
    """The settings of the other team's controller, or None when no opponent plays.

    Raises SettingsError (its message starting `opponent:`) on a bad file or override."""
    opp = settings.opponent
    if not opp.plays:
        return None
    if settings.backend not in ("pybullet", "mujoco"):  # one world, two controllers
        raise SettingsError([f"opponent: {opp.strategy!r} plays only on the pybullet and mujoco "
                             f"backends (got backend {settings.backend!r}); use --opponent still"])
    cli = {"team": OTHER_TEAM[settings.team], "strategy": opp.strategy}
    try:
        theirs = load_settings(opp.config, opp.overrides, env={}, cli=cli)
    except SettingsError as exc:
        raise SettingsError([f"opponent: {p}".replace("(from --set ", "(from --opponent-set ")
                             for p in exc.problems]) from None
    world = {name: getattr(settings, name) for name in type(settings).model_fields
             if name not in PER_ROBOT}
    sim = settings.sim.model_copy(
        update={name: getattr(theirs.sim, name) for name in PER_ROBOT_SIM})
    world["sim"] = sim
    if "realism" in world:
        world["realism"] = _their_realism(settings, theirs.team)
    # Head to head both ways: the opponent knows it has one (our team plays our strategy).
    world["opponent"] = opp.model_copy(update={"strategy": settings.strategy.name,
                                               "config": None, "overrides": []})
    return theirs.model_copy(update=world, deep=True)


def _their_realism(settings: Settings, team: str):
    """Our realism (the world's truth) for the other robot: a team-dependent field that our
    profile filled takes the profile's value for their team; one set explicitly stays ours."""
    r = settings.realism
    ours = profile_values(r.profile, settings.team)
    theirs = profile_values(r.profile, team)
    update = {f: theirs[f] for f in TEAM_REALISM
              if tuple(getattr(r, f)) == tuple(ours[f])}
    return r.model_copy(update=update)
