"""Two controllers over scripted fakes in one fake world, on one lockstep clock (no simulator).

The fake arena holds the blocks in the world frame; each team's view shows them in its own
base frame (bases at world y = +/-0.99, parallel to the world frame), without the blocks the
other robot holds: a block one robot takes disappears for the other. Each SharedFakeRobot
moves instantly at the end of a call, like test_skills.FakeRobot, but its calls take their
time as ticks of the one shared clock (app.backends.sim.lockstep.Lockstep).
"""

from __future__ import annotations

import math

import numpy as np

from states.robot import CameraFrame, ExecResult, GripperState, JointState
from app.backends.sim.lockstep import Lockstep
from motion import kinematics, panda
from settings.model import Settings
from states.controller import run_match
from states.strategies import get_strategy
from states.strategies.seed import SAFE
from test_skills import BLOCK, CATCH_TOL, GRIPPER_S, TURNTABLE_RADIUS, FakePerception, rot_z

DT = 0.01  # [s] one tick of the shared fake clock
BASE_Y = {"blue": 0.99, "red": -0.99}  # [m] world y of each robot base
STATIC_LOCAL = (0.562, 0.169)  # [m] blue's static platform centre, blue-local (red: y negated)
RING_R = 0.2413  # [m]
OMEGA = 0.0523  # [rad/s]
CONTESTED_DEG = -120.0  # [deg] world angle of the one dynamic block: red's zone comes first


def world_block(x, y, z=0.225, yaw=0.0):
    T = np.eye(4)
    T[:3, :3] = rot_z(yaw)
    T[:3, 3] = (x, y, z)
    return T


class FakeArena:
    """Blocks in the world frame; each robot holds at most one; the turntable at the origin."""

    def __init__(self, blocks):
        self.blocks = {n: T.copy() for n, T in blocks.items()}
        self.held: dict[str, tuple[str, np.ndarray]] = {}  # team -> (block, T_tcp_block)
        self.t = 0.0
        self.ticks = 0

    def kind(self, name):
        return "dynamic" if name.endswith("dynamic") else "static"

    def on_turntable(self, T):
        return np.hypot(T[0, 3], T[1, 3]) < TURNTABLE_RADIUS and T[2, 3] < 0.26

    def tick(self):
        """One step of the shared clock: free dynamic blocks on the turntable turn."""
        self.ticks += 1
        self.t = self.ticks * DT
        R = np.eye(4)
        R[:3, :3] = rot_z(OMEGA * DT)
        taken = {name for name, _ in self.held.values()}
        for name, T in self.blocks.items():
            if name not in taken and self.kind(name) == "dynamic" and self.on_turntable(T):
                self.blocks[name] = R @ T


class TeamView:
    """The arena as one team's FakePerception sees it (FakeWorld's interface, base frame)."""

    def __init__(self, arena: FakeArena, team: str):
        self.arena, self.team = arena, team
        self.T_world_base = np.eye(4)
        self.T_world_base[1, 3] = BASE_Y[team]
        self.T_base_world = np.linalg.inv(self.T_world_base)

    @property
    def held(self):
        return self.arena.held.get(self.team, (None,))[0]

    @property
    def blocks(self):
        """Block poses in this base frame; a block the other robot holds is gone."""
        theirs = {name for team, (name, _) in self.arena.held.items() if team != self.team}
        return {n: self.T_base_world @ T for n, T in self.arena.blocks.items() if n not in theirs}

    def kind(self, name):
        return self.arena.kind(name)

    def on_turntable(self, T):
        return self.arena.on_turntable(self.T_world_base @ T)

    def turned(self, T, dt):
        R = np.eye(4)
        R[:3, :3] = rot_z(OMEGA * dt)
        return self.T_base_world @ R @ self.T_world_base @ T


class SharedFakeRobot:
    """A scripted Robot on the shared clock: a call takes its time in ticks, then the arm is
    where the call ends (instant, exact motion); the fingers catch a block at the TCP."""

    def __init__(self, arena: FakeArena, view: TeamView, clock):
        self.arena, self.view, self.clock = arena, view, clock
        self.q = np.array(SAFE, dtype=float)
        self.width = panda.GRIPPER_MAX_WIDTH
        self.closes = 0

    def _ticks_until(self, t_end):
        while self.arena.t < t_end - 1e-9:
            yield

    def _pass(self, seconds: float) -> None:
        self.clock.drive(self._ticks_until(self.arena.t + max(0.0, seconds)))

    def _tcp_world(self):
        return self.view.T_world_base @ kinematics.forward(self.q)

    def _follow(self):
        if self.view.team in self.arena.held:
            name, T_tcp_block = self.arena.held[self.view.team]
            self.arena.blocks[name] = self._tcp_world() @ T_tcp_block

    def time(self):
        return self.arena.t

    def joint_state(self):
        return JointState(self.q.copy(), np.zeros(7), self.arena.t)

    def execute(self, trajectory, deadline=None, stop_on_contact=False):
        now = self.arena.t
        if deadline is not None and now + trajectory.duration > deadline:
            self._pass(deadline - now)
            self.q = trajectory.at(max(deadline - now, 0.0))[0]
            self._follow()
            return ExecResult(False, "deadline", self.arena.t, self.q.copy())
        self._pass(trajectory.duration)
        self.q = trajectory.end.copy()
        self._follow()
        return ExecResult(True, "", self.arena.t, self.q.copy())

    def gripper(self, width, force, deadline):
        target = float(np.clip(width, 0.0, panda.GRIPPER_MAX_WIDTH))
        team = self.view.team
        if target >= self.width:  # opening: the held block drops straight down onto a support
            if team in self.arena.held:
                name, _ = self.arena.held.pop(team)
                T = self.arena.blocks[name]
                support = 0.2
                for other, T2 in self.arena.blocks.items():
                    if other != name and np.hypot(*(T2[:2, 3] - T[:2, 3])) < BLOCK * 0.8:
                        support = max(support, T2[2, 3] + BLOCK / 2)
                yaw = math.atan2(T[1, 0], T[0, 0])
                self.arena.blocks[name] = world_block(T[0, 3], T[1, 3], support + BLOCK / 2, yaw)
            self.width = target
        else:
            caught = None
            tcp = self._tcp_world()
            taken = {n for n, _ in self.arena.held.values()}
            for name, T in self.arena.blocks.items():
                if name not in taken and np.linalg.norm(T[:3, 3] - tcp[:3, 3]) < CATCH_TOL:
                    caught = name
                    self.arena.held[team] = (name, np.linalg.inv(tcp) @ T)
                    break
            self.closes += 1
            self.width = BLOCK if caught else target
        took = GRIPPER_S + panda.GRIPPER_MAX_WIDTH / 0.1
        self._pass(min(took, max(deadline - self.arena.t, 0.0)))
        return self.gripper_state()

    def gripper_state(self):
        return GripperState((self.width / 2, self.width / 2), (0.0, 0.0), self.arena.t)

    def camera(self):
        K = np.array([[494.0, 0, 400.0], [0, 494.0, 223.0], [0, 0, 1.0]])
        T = kinematics.forward(self.q) @ panda.T_EE_CAMERA
        self.frames = getattr(self, "frames", 0) + 1
        image = np.zeros((448, 800, 3), np.uint8)
        image.flat[:4] = np.frombuffer(self.frames.to_bytes(4, "little"), np.uint8)  # sensor
        return CameraFrame(image, K, T, self.arena.t)  # noise: no two frames the same

    def wait(self, seconds):
        self._pass(seconds)

    def enable(self):
        return True


def _arena() -> FakeArena:
    blocks = {}
    for team, block in (("blue", 0), ("red", 4)):
        s = 1.0 if team == "blue" else -1.0
        blocks[f"cube{block}_static"] = world_block(STATIC_LOCAL[0],
                                                    BASE_Y[team] + s * STATIC_LOCAL[1])
    a = math.radians(CONTESTED_DEG)
    blocks["cube8_dynamic"] = world_block(RING_R * math.cos(a), RING_R * math.sin(a), yaw=0.3)
    return FakeArena(blocks)


def play_two(duration: float = 90.0):
    """Both teams play `seed` in one fake arena; returns (results by team, arena, robots)."""
    arena = _arena()
    lock = Lockstep(arena.tick)
    robots, jobs = {}, {}
    for team in ("blue", "red"):
        s = Settings(team=team)
        s.match.duration_s = duration
        view = TeamView(arena, team)
        robot = SharedFakeRobot(arena, view, lock.add(team))
        perception = FakePerception(view)
        strategy = get_strategy("seed")(s)
        robots[team] = robot
        jobs[team] = (lambda r=robot, p=perception, s=s, st=strategy:
                      run_match(r, p, s, st, duration))
    results = lock.run(jobs)
    return results, arena, robots


def _placed_on_goal(arena: FakeArena, team: str) -> set[str]:
    """Blocks resting over the team's goal platform (world frame)."""
    s = 1.0 if team == "blue" else -1.0
    gx, gy = STATIC_LOCAL[0], BASE_Y[team] - s * STATIC_LOCAL[1]
    return {n for n, T in arena.blocks.items()
            if abs(T[0, 3] - gx) < 0.125 and abs(T[1, 3] - gy) < 0.125}


def test_two_controllers_share_one_world_and_one_clock():
    """Both stack their static block; the one dynamic block reaches red's reach first, so red
    takes it; blue, which had planned on it too, finds it gone (a miss or no block in reach)
    and ends without it; both matches end on the one clock, within the match and overtime."""
    results, arena, robots = play_two()
    blue, red = results["blue"], results["red"]
    assert red.stacked == {"static": 1, "dynamic": 1}, red.failures
    assert blue.stacked == {"static": 1, "dynamic": 0}, blue.failures
    assert _placed_on_goal(arena, "red") == {"cube4_static", "cube8_dynamic"}
    assert _placed_on_goal(arena, "blue") == {"cube0_static"}
    assert blue.final_state == red.final_state == "Done"
    t_red_held = next(r["t"] for r in red.transitions if r["trigger"] == "held"
                      and r["source"].startswith("Dynamic"))
    blue_dynamic = [r for r in blue.transitions if r["source"] == "Dynamic_Grasp_Verify"]
    assert all(r["trigger"] == "missed" and r["t"] > t_red_held for r in blue_dynamic)
    assert "no dynamic block" in blue.blackboard.stop_reason or blue_dynamic
    assert max(blue.elapsed_s, red.elapsed_s) <= 90.0 + 20.0 + 1e-6
    assert arena.t >= max(blue.elapsed_s, red.elapsed_s) - DT


def test_two_controller_match_is_deterministic():
    """The same two-robot fake match twice gives the same transitions for both robots."""
    first, _, _ = play_two(60.0)
    second, _, _ = play_two(60.0)
    for team in ("blue", "red"):
        assert first[team].transitions == second[team].transitions, team
