"""One match on any backend: the backend's parts, one controller per team that plays, the
start signal, the referee where there is one, the run report.

Data flows one way: settings -> backend + perception -> state machine -> motion -> backend.
Every controller is the same full stack - the backend's robot behind the safety gate, its own
perception (audited against the world's truth where the backend has it), its own settings and
strategy - alone or head to head; the backends differ only behind `app.backends.base`.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Any, Callable

from app import backends
from app.backends.base import RobotParts, Session
from app.match.audit import AuditedPerception
from app.match.faults import fault_report
from app.match.progress import MatchProgress
from app.match.race import race
from app.match.report import calibration_report, interrupted_report, outcome, run_report
from app.match.safety import SafeRobot
from motion.trajectory import Limits
from settings.model import Settings
from settings.opponent import OTHER_TEAM, opponent_settings
from states.controller import MatchResult, run_match
from states.strategies import get_strategy


def limits(settings: Settings) -> Limits:
    """The motion limits the settings allow (the Panda's, scaled down)."""
    r = settings.robot
    return Limits.scaled(r.velocity_scale, r.acceleration_scale, r.jerk_scale)


def perception_for(settings: Settings, parts: RobotParts):
    """The controller's perception over a backend's parts: our pipeline on the wrist frames, or
    (`perception.source = course`) the course's detections through our fusion; audited against
    the world's truth where the backend has it."""
    from app.perception import Perception
    from app.perception.course import CoursePerception

    # head to head, a turntable block that should be in view but is not was taken: forget it
    own = Perception.from_settings(settings, forget_unseen=settings.opponent.plays,
                                   believed=parts.T_ee_camera)
    perception = own
    if settings.perception.source == "course":
        perception = CoursePerception(own, parts.detector, parts.feed)
    if parts.truth is not None:
        perception = AuditedPerception(perception, parts.truth)
    return perception


@dataclass
class Side:
    """One team's controller and what it drives."""

    settings: Settings
    parts: RobotParts
    robot: SafeRobot
    perception: Any  # app.perception.Perception, maybe course-fed, maybe audited
    strategy: Any  # states.strategy.Strategy
    result: MatchResult | None = field(default=None)

    @property
    def team(self) -> str:
        return self.settings.team

    @property
    def sim(self):
        """The backend's own robot (the simulator's, for observers)."""
        return self.parts.robot

    def play(self, on_transition: Callable | None = None) -> MatchResult:
        """From the start signal to Done: the match ends `match.duration_s` of backend time
        after the robot's clock read at the start."""
        deadline = self.robot.time() + self.settings.match.duration_s
        self.result = run_match(self.robot, self.perception, self.settings, self.strategy,
                                deadline, on_transition=on_transition)
        return self.result

    def safety(self) -> dict[str, Any]:
        """The backend's monitor (none on hardware) plus the commands the gate refused."""
        safety = dict(self.parts.safety())
        safety["refused"] = len(self.robot.refused)
        safety["violations"] = int(safety.get("violations", 0)) + len(self.robot.refused)
        return safety

    def source(self) -> dict[str, Any]:
        """Where its detections came from (backends with the course's detector)."""
        from app.perception.course import CoursePerception

        inner = getattr(self.perception, "perception", self.perception)
        if isinstance(inner, CoursePerception):
            return {"source": "course", "feed": inner.feed, "unknown_names": len(inner.unknown)}
        return {"source": self.settings.perception.source, "feed": "our OpenCV pipeline"}


def build_side(settings: Settings, parts: RobotParts) -> Side:
    strategy = get_strategy(settings.strategy.name)(settings)
    robot = SafeRobot(parts.robot, limits(settings), settings.safety.floor_z,
                      settings.safety.joint_margin)
    return Side(settings, parts, robot, perception_for(settings, parts), strategy)


class Match:
    """Our side and, head to head, theirs, in one backend session."""

    def __init__(self, session: Session, settings: Settings, opponent: Settings | None):
        self.session = session
        self.world = session.world
        by_team = {settings.team: settings}
        if opponent is not None:
            by_team[opponent.team] = opponent
        built = {team: build_side(by_team[team], parts)
                 for team, parts in session.robots.items()}  # the backend's turn order
        self.ours = built[settings.team]
        self.theirs = None if opponent is None else built[opponent.team]
        self.other_team = OTHER_TEAM[settings.team]

    @property
    def sides(self) -> list[Side]:
        return [self.ours] + ([] if self.theirs is None else [self.theirs])

    def score_so_far(self, team: str) -> int | None:
        """The referee's score now (the application's work, charged to nobody)."""
        if not self.session.has_referee:
            return None
        with self.ours.parts.uncharged():
            return self.session.score(team).total

    def play(self, on_transition: Callable | None = None,
             on_their_transition: Callable | None = None) -> None:
        """The start signal, then every controller to its end (`on_transition`: ours,
        `on_their_transition`: the opponent's, for the video's header)."""
        self.session.start()  # the controllers compute nothing before this
        hooks = {self.ours.team: on_transition}
        if self.theirs is not None:
            hooks[self.theirs.team] = on_their_transition
        self.session.run({side.team: (lambda side=side: side.play(hooks[side.team]))
                          for side in self.sides})


def opponent_entry(match: Match, settings: Settings, theirs) -> dict[str, Any]:
    """The run report's `opponent`: {team, strategy, score, stacked, safety, ...}."""
    entry: dict[str, Any] = {
        "team": match.other_team,
        "strategy": settings.opponent.strategy,
        "score": theirs.total,
        "stacked": theirs.stacked,
        "blocks": [vars(b) for b in theirs.blocks],
        "safety": None,
    }
    side = match.theirs
    if side is not None and side.result is not None:
        r = side.result
        entry.update(
            safety=side.safety(),
            elapsed_s=round(r.elapsed_s, 2),
            believed_stacked=r.stacked,
            final_state=r.final_state,
            perception=side.perception.stats(),
            charged_compute_s=round(side.parts.charged_s(), 2),
            failures=r.failures,
            race=race(r.transitions),
            transitions=r.transitions,
            settings=side.settings.model_dump(mode="json"),
        )
    return entry


class MatchInterrupted(KeyboardInterrupt):
    """Ctrl-C or SIGTERM stopped the match; `report` is its run report so far
    (`report.interrupted_report`). A KeyboardInterrupt still, for whoever catches those."""

    def __init__(self, report: dict[str, Any]):
        super().__init__(report["error"])
        self.report = report


@dataclass
class _SoFar:
    """What is known of our side at any moment without asking the backend: the transitions
    and the blocks the controller believes stacked (a match stopped by a signal reports it)."""

    transitions: list[dict] = field(default_factory=list)
    stacked: dict[str, int] = field(default_factory=dict)
    wall0: float = field(default_factory=time.perf_counter)  # [s] the report's wall clock zero

    def tap(self, on_transition: Callable | None) -> Callable:
        def seen(record: dict, stacked: dict) -> None:
            self.transitions.append(record)
            self.stacked = dict(stacked)
            if on_transition is not None:
                on_transition(record, stacked)

        return seen


def play(settings: Settings, progress: MatchProgress | None = None,
         observers: list | None = None) -> dict[str, Any]:
    """Play one match on the settings' backend; returns the run report (DESIGN section 5).

    `observers`: factories of `app.viz.observe.Observer` (video, Rerun log, report traces),
    for backends whose world can be watched; their report sections are added to the report.
    A KeyboardInterrupt (Ctrl-C, or SIGTERM as app.cli raises it, its text naming the signal)
    ends the match at once and raises MatchInterrupted with the report so far; the observers'
    files are removed and the backend closed as on any error."""
    so_far = _SoFar()
    try:
        return _play(settings, progress, observers, so_far)
    except KeyboardInterrupt as exc:
        if progress is not None:
            progress.close()
        why = f"interrupted by {exc.args[0] if exc.args else 'SIGINT'}"
        raise MatchInterrupted(interrupted_report(settings, why, so_far.transitions,
                                                  so_far.stacked, so_far.wall0)) from exc


def _play(settings: Settings, progress: MatchProgress | None, observers: list | None,
          so_far: _SoFar) -> dict[str, Any]:
    from app.viz.observe import Watch

    backend = backends.load(settings.backend)
    opponent = opponent_settings(settings)  # None unless the other team's Panda plays
    so_far.wall0 = wall0 = time.perf_counter()
    with backend.open(settings, opponent) as session, Watch(observers) as watch:
        match = Match(session, settings, opponent)
        ours = match.ours
        if progress is not None and session.has_referee:
            progress.score_fn = lambda: match.score_so_far(settings.team)
            if opponent is not None:
                progress.opponent_score_fn = lambda: match.score_so_far(match.other_team)
        hooks = watch.attach(match, progress)  # a no-op without observers
        hooks["on_transition"] = so_far.tap(hooks["on_transition"])
        match.play(**hooks)  # the start signal, then the match to its end
        result = ours.result
        observed = watch.finish(result)
        fields: dict[str, Any] = {"score": None, "blocks": [], "stacked": result.stacked}
        if result.lost is not None:  # the backend is gone: nothing more to ask it
            refused = len(ours.robot.refused)
            fields.update(perception=None, error=result.lost,
                          safety={"violations": refused, "refused": refused,
                                  "monitor": "unavailable: the backend was lost"})
        else:
            fields.update(_backend_fields(session, match, settings))
    if progress is not None:
        progress.close()
    return run_report(settings, result, wall0, result.elapsed_s, **fields, **observed)


def _backend_fields(session: Session, match: Match, settings: Settings) -> dict[str, Any]:
    """What the backend knows at the end: the referee's score and the opponent's (simulation),
    the perception statistics, the safety totals and the backend's own section."""
    ours, result = match.ours, match.ours.result
    fields: dict[str, Any] = {}
    if session.has_referee:
        final = session.score(settings.team)
        theirs = session.score(match.other_team)
        fields.update(score=final.total, blocks=[vars(b) for b in final.blocks],
                      stacked=final.stacked)
    fields["perception"] = ours.perception.stats() if ours.parts.truth else None
    if ours.parts.detector is not None:
        fields["perception_source"] = ours.source()
    fields["calibration"] = calibration_report(result.blackboard.calibration,
                                               ours.parts.T_ee_camera_true)
    fields["safety"] = ours.safety()
    if session.has_referee:
        fields["opponent"] = opponent_entry(match, settings, theirs)
        fields["result"] = outcome(final, theirs, result,
                                   None if match.theirs is None else match.theirs.result)
    fields.update(session.report(settings.team))
    if "faults" in fields:  # the backend's injections, matched with what we noticed
        fields["faults"] = fault_report(fields["faults"], result.notices, result.transitions,
                                        {b["name"] for b in fields["blocks"]})
    return fields
