"""The tick loop of a match: in backend time, no threads, no transitions Timeout.

One tick fires one trigger. The transition's `after_state_change` hooks log it (a record
{t, source, dest, trigger}) and run the entered state's action (`states.actions`), which
returns the outcome that the next tick fires. An exception in an action goes through
`on_exception` to Recover. Before each tick the loop applies the match clock: once the match is
over, a state that holds nothing ends the match (`timeup`), a held block is still placed
(within the strategy's overtime) or else set down by Recover.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Callable

from settings.model import Settings
from states import machine
from states.actions import ACTIONS, Cycle
from states.blackboard import Blackboard
from states.robot import BackendLost
from states.skills import PerceptionLike, Skills
from states.strategy import Strategy

MAX_TICKS = 2000  # [1] a match never needs this many transitions; beyond it something loops
FINISHING = ("Grasp_Verify", "Place_Retreat")  # states that still run after the match end


@dataclass
class MatchResult:
    """What a match did, for the run report."""

    transitions: list[dict]  # {t, source, dest, trigger}, backend time [s]
    failures: list[dict]  # {t, state, reason}
    stacked: dict[str, int]  # {"static": n, "dynamic": m} as measured on the tower
    final_state: str
    elapsed_s: float  # [s] backend time from start to Done
    blackboard: Blackboard = field(repr=False)
    lost: str | None = None  # the backend went away mid-match (BackendLost), in one line
    notices: list[dict] = field(default_factory=list)  # what the skills noticed (Skills.note)

    def beliefs(self) -> dict[str, Any]:
        return self.blackboard.beliefs()


class Controller:
    """Runs one match: the machine, the blackboard and the actions over the skills."""

    def __init__(
        self,
        skills: Skills,
        strategy: Strategy,
        settings: Settings,
        clock_deadline: float,
        on_transition: Callable[[dict, dict[str, int]], None] | None = None,
    ):
        self.skills = skills
        self.on_transition = on_transition  # called with (record, stacked) after each transition
        self.strategy = strategy
        self.settings = settings
        self.bb = Blackboard(team=settings.team, match_end=float(clock_deadline))
        self.records: list[dict] = []
        self.cycle: Cycle | None = None  # the current pick-and-place cycle's plans
        self.phase = "Static"  # the last phase entered (Recover returns to it)
        self.deadline = 0.0  # [s] backend time the current state must be done by
        self.model = machine.Model()
        self.machine = machine.build(
            self.model,
            prepare=[self._remember_source],
            after_state_change=[self._log, self._act],
            on_exception=[self._on_exception],
        )
        self.placed: tuple[str, str] | None = None  # (name, kind) of the block just released
        self.held_recoveries = 0  # [1] Recover entries with a block held since the last place
        self.leave_level = False  # a tall tower's place retreated: the next move away from
        #                           it starts level (actions.context._leave_tower)
        self._source = self.model.state
        self._pending: str | None = None

    # -- the machine's hooks --------------------------------------------------------------
    def _remember_source(self, event) -> None:
        self._source = self.model.state

    def _log(self, event) -> None:
        now = self.skills.time()
        self.bb.now = now
        state = self.model.state
        record = {"t": round(now, 3), "source": self._source, "dest": state,
                  "trigger": event.event.name}  # fmt: skip
        self.records.append(record)
        if self.on_transition is not None:
            self.on_transition(record, dict(self.bb.stacked))
        phase = machine.phase_of(state)
        if phase is not None:
            self.phase = phase
        local = machine.local_name(state)
        finishing = self.bb.holding is not None or state == "Recover" or local in FINISHING
        end = self.bb.match_end + (self.strategy.overtime_s if finishing else 0.0)
        self.deadline = min(now + self.strategy.budget(local), end)

    def _act(self, event) -> None:
        self._pending = self._clock()
        if self._pending is None:
            action = ACTIONS.get(machine.local_name(self.model.state))
            self._pending = action(self) if action is not None else None

    def _clock(self) -> str | None:
        """The match clock's verdict before a state acts: None to let it act, else a trigger.

        Once the match is over, a state that holds nothing ends the match (but Verify still
        reads the fingers, Retreat still backs off and measures the tower, Recover decides for
        itself); a held block is still placed until the strategy's overtime passes, then
        Recover sets it down.
        """
        now = self.skills.time()
        self.bb.now = now
        state = self.model.state
        local = machine.local_name(state)
        if machine.phase_of(state) is None or now < self.bb.match_end or local in FINISHING:
            return None
        if self.bb.holding is None:
            self.bb.stop_reason = self.bb.stop_reason or "match time is up"
            return "timeup"
        if now >= self.bb.match_end + self.strategy.overtime_s:
            self.bb.fail(state, "overtime passed with a block held")
            return "fail"
        return None

    def _on_exception(self, event) -> None:
        err = event.error
        if not isinstance(err, Exception):  # Ctrl-C, SystemExit, a test's timeout: not the
            raise err  # robot's failure (transitions hands on BaseException): end the match
        if isinstance(err, BackendLost):  # nothing to recover with: end the match (run)
            raise err
        self.bb.now = self.skills.time()
        self.bb.fail(self.model.state, f"{type(err).__name__}: {err}")
        self._pending = "fail"

    # -- the loop -------------------------------------------------------------------------
    def run(self) -> MatchResult:
        """Fire `start`, then each state's outcome, until Done (or MAX_TICKS, a bug guard)."""
        t0 = self.skills.time()
        self.bb.now = t0
        ticks = 0
        lost = None
        try:
            self.model.trigger("start")
            while self.model.state != machine.FINAL:
                ticks += 1
                if ticks > MAX_TICKS:
                    self.bb.fail(self.model.state, f"gave up after {MAX_TICKS} transitions")
                    self.bb.stop_reason = "transition limit reached"
                    break
                # None here means an action returned nothing; an outcome the table lacks from
                # this state raises MachineError, which on_exception turns into "fail" like any
                # error.
                trigger, self._pending = self._pending or "fail", None
                self.model.trigger(trigger)
        except BackendLost as exc:  # the last known time stands for the end
            lost = f"{type(exc).__name__}: {exc}"
            self.bb.fail(self.model.state, lost)
            self.bb.stop_reason = f"backend lost: {exc}"
        return MatchResult(
            transitions=self.records,
            failures=[f.as_dict() for f in self.bb.failures],
            stacked=dict(self.bb.stacked),
            final_state=self.model.state,
            elapsed_s=(self.bb.now if lost else self.skills.time()) - t0,
            blackboard=self.bb,
            lost=lost,
            notices=list(self.skills.notices),
        )


def run_match(
    robot,
    perception: PerceptionLike,
    settings: Settings,
    strategy: Strategy,
    clock_deadline: float | None = None,
    *,
    on_transition: Callable[[dict, dict[str, int]], None] | None = None,
) -> MatchResult:
    """Play one match from the start signal until Done; `clock_deadline` [s] is the backend
    time the match ends (default: settings.match.duration_s). `on_transition(record, stacked)`
    is called after every transition (progress display)."""
    skills = Skills(robot, perception, settings.robot, settings.safety, settings.tolerances)
    end = settings.match.duration_s if clock_deadline is None else clock_deadline
    return Controller(skills, strategy, settings, end, on_transition).run()
