"""The scheduled faults of `settings.faults` (see `settings.faults`), injected into the simulated
world and into our robot's backend calls: `FaultInjector`.

World events (the turntable held, the tower's top block pushed off, a static block moved) run
from the world's step hook at their time on our robot's clock; the robot's own (a frozen or
dark camera, a protective stop, a slipping grasp, a stalled computation) are asked by
`SimRobot` at its calls. Which block, which way: drawn from the match seed. Each injection is
recorded (`records`) for the report, which matches it with what the controller noticed; the
controller itself never reads any of this.
"""

from __future__ import annotations

import math

import numpy as np
import pybullet as pb

from app import tags
from app.backends.sim import layout
from app.backends.sim.world import HAND_LINK
from settings import faults as spec

BUMP_SPEED = 1.5  # [m/s] the push given to the tower's top block (it slides off the tower)
PUSH_STEPS = 3  # [1] physics steps the push lasts
BUMP_SPREAD = math.radians(60)  # [rad] the push's direction about "away from our robot"
SLIP_AFTER_S = 0.15  # [s] into the lift after the grasp, the block loses its hold
SLIP_S = 0.6  # [s] the block's friction stays off this long (it has fallen out by then)
STALL_TORQUE = 200.0  # [N m] the hand that holds the turntable still
NUDGE_TRIES = 24  # [1] directions tried for a nudge that stays on the platform
NUDGE_EDGE = 0.005  # [m] a nudged block stays this far inside the platform's edge
NUDGE_CLEARANCE = 1.6  # [block sizes] a nudged block's centre from any other's (> sqrt 2)
NUDGE_HAND = 0.12  # [m] a nudge moves no block within this of our hand, nor to there: a block
#                   pushed into a descending hand is a collision no controller avoids
ON_SURFACE_TOL = 0.01  # [m] a block "rests on" a surface when its centre is this close


class FaultInjector:
    """Our robot's faults in one world; `now` reads our robot's backend time."""

    def __init__(self, world, team: str, faults: list[str], seed: int, now):
        self.world = world
        self.team = team
        self.now = now
        self.faults = spec.parse_all(faults)
        self.rng = np.random.default_rng([seed, 0xFA017])
        self.records: list[dict] = [dict(f.as_dict(), injected_t=None) for f in self.faults]
        self._done = [False] * len(self.faults)
        self._ends: dict[int, float] = {}  # fault index -> [s] when its effect ends
        self.grasps = 0  # [1] grasp commands made (grasp_slip counts them)
        self._slip: int | None = None  # the grasp_slip fault waiting for the lift
        self._slip_body: tuple[int, float, float] | None = None  # body, friction, restore t
        self._stop: int | None = None  # the arm_stop in force
        self._push: tuple | None = None  # (body, force [N], steps left) of a tower bump
        world.on_step.append(self._tick)

    # -- bookkeeping ------------------------------------------------------------------------
    def _inject(self, i: int, **detail) -> None:
        """Record fault i as injected: at its time T (a state that began then, whether or not
        a call met it at once), or now (grasp_slip). Its effect lasts until T + seconds."""
        self._done[i] = True
        f, rec = self.faults[i], self.records[i]
        t0 = self.now() if f.t is None else f.t
        rec["injected_t"] = round(t0, 3)
        rec.update(detail)
        if f.seconds:
            self._ends[i] = t0 + f.seconds
            rec["ends_t"] = round(self._ends[i], 3)

    def _active(self, name: str) -> int | None:
        """The index of a fault of `name` in force now (injected, not yet over), if any."""
        now = self.now()
        for i, f in enumerate(self.faults):
            if f.name != name or f.t is None:
                continue
            if not self._done[i] and now >= f.t:
                self._inject(i)
            if self._done[i] and now < self._ends.get(i, -1.0):
                return i
        return None

    def report(self) -> list[dict]:
        return [dict(r) for r in self.records]

    # -- the world's events ------------------------------------------------------------------
    def _tick(self) -> None:
        if self._push is not None:  # applied at the next step (PyBullet clears it after)
            body, force, left = self._push
            pos = self.world.p.getBasePositionAndOrientation(body)[0]
            self.world.p.applyExternalForce(body, -1, force, pos, pb.WORLD_FRAME)
            self._push = (body, force, left - 1) if left > 1 else None
        now = self.now()
        for i, f in enumerate(self.faults):
            if self._done[i] or f.t is None or now < f.t:
                continue
            if f.name == "turntable_stall":
                self.world.hold_turntable(True)
                self._inject(i)
            elif f.name == "tower_bump":
                self._bump(i)
            elif f.name == "block_nudge":
                self._nudge(i)
        for i, end in list(self._ends.items()):
            if now >= end and self.faults[i].name == "turntable_stall":
                del self._ends[i]
                if not any(self.faults[j].name == "turntable_stall" for j in self._ends):
                    self.world.hold_turntable(False)
        if self._slip_body is not None and now >= self._slip_body[2]:
            body, friction, _ = self._slip_body
            self.world.p.changeDynamics(body, -1, lateralFriction=friction)
            self._slip_body = None

    def _ours(self, kind: str) -> list:
        """Our team's blocks of `kind` ("static") or all dynamic ones."""
        mine = set(tags.team_static_blocks(self.team))
        return [b for b in self.world.blocks.values()
                if b.kind == kind and (kind != "static" or b.block in mine)]

    def _bump(self, i: int) -> None:
        """Push the top block of our tower off it (a tower is two or more blocks on our goal
        platform's footprint; one block alone is not bumped)."""
        w, a = self.world, self.world.arena
        cx, cy = layout.goal_platform_xy(a, self.team)
        half = a.platform_size / 2
        on = []
        for b in w.blocks.values():
            x, y, z = w.p.getBasePositionAndOrientation(b.body)[0]
            if abs(x - cx) < half and abs(y - cy) < half and z > w.goal_top[self.team]:
                on.append((z, b, (x, y)))
        if len(on) < 2:
            self._inject(i, skipped="no tower to bump")
            return
        z, top, (x, y) = max(on, key=lambda e: e[0])
        bx, by = layout.base_xy(a, self.team)
        away = math.atan2(y - by, x - bx) + self.rng.uniform(-BUMP_SPREAD, BUMP_SPREAD)
        v = (BUMP_SPEED * math.cos(away), BUMP_SPEED * math.sin(away), 0.0)
        w.wake([b.body for _, b, _ in on])
        # a push over PUSH_STEPS steps (a velocity reset of a block resting on another is
        # undone by the next step's contact solve: measured, it moved 0.003 mm)
        self._push = (top.body, [a.block_mass * c / (PUSH_STEPS * w.dt) for c in v], PUSH_STEPS)
        self._inject(i, block=top.name, level=len(on))

    def _nudge(self, i: int) -> None:
        """Move one of our static blocks still on our static platform by the fault's distance,
        in a seeded direction that keeps it on the platform (the farthest that fits if none)."""
        w, a, f = self.world, self.world.arena, self.faults[i]
        cx, cy = layout.static_platform_xy(a, self.team)
        top = w._surface_z(f"{self.team}_static_platform")
        robots = set(w.robots.values())
        half = a.platform_size / 2
        hand = np.array(w.p.getLinkState(w.robots[self.team], HAND_LINK)[0][:2])

        def resting(b) -> bool:  # on our static platform, and not at (or in) our hand
            x, y, z = w.block_pose(b.name)[:3, 3]
            return (abs(z - top - a.block_size / 2) < ON_SURFACE_TOL and abs(x - cx) < half
                    and abs(y - cy) < half and np.hypot(x - hand[0], y - hand[1]) > NUDGE_HAND
                    and not any(cp[2] in robots for cp in w.contacts(b.body)))

        resting = [b for b in self._ours("static") if resting(b)]
        if not resting:
            self._inject(i, skipped="no static block on the platform away from our hand")
            return
        block = resting[int(self.rng.integers(len(resting)))]
        T = w.block_pose(block.name)
        others = [w.block_pose(n)[:2, 3] for n in w.blocks if n != block.name]
        room = a.platform_size / 2 - a.block_size / 2 - NUDGE_EDGE
        best = None
        for _ in range(NUDGE_TRIES):
            ang = self.rng.uniform(-math.pi, math.pi)
            d = np.array([math.cos(ang), math.sin(ang)])
            # the farthest along d that stays within the platform's square
            x0, y0 = T[0, 3] - cx, T[1, 3] - cy
            reach = min(_room_along(x0, d[0], room), _room_along(y0, d[1], room))
            step = min(f.distance, reach)
            while step > 0 and (_too_close(T[:2, 3] + step * d, others, a.block_size)
                                or np.hypot(*(T[:2, 3] + step * d - hand)) <= NUDGE_HAND):
                step -= a.block_size / 10  # short of the block in the way
            step = max(step, 0.0)
            if best is None or step > best[0]:
                best = (step, d)
            if step >= f.distance:
                break
        step, d = best
        T2 = T.copy()
        T2[:2, 3] += step * d
        w.place_block(block.name, T2)
        self._inject(i, block=block.name, moved_m=round(float(step), 4))

    # -- our robot's calls ---------------------------------------------------------------------
    def camera(self) -> str | None:
        """How the camera answers now: None (normally), "freeze", "restamp", "blackout"."""
        mode = None
        i = self._active("camera_blackout")
        if i is not None:
            mode = "blackout"
        else:
            i = self._active("camera_freeze")
            if i is not None:
                mode = "restamp" if self.faults[i].restamp else "freeze"
        if i is not None:  # the first request that met it (latency of noticing from there)
            self.records[i].setdefault("first_request_t", round(self.now(), 3))
        return mode

    def compute_extra(self) -> float:
        """[s] the stalled computation to charge at this call (once per compute_stall)."""
        extra = 0.0
        for i, f in enumerate(self.faults):
            if f.name == "compute_stall" and not self._done[i] and self.now() >= f.t:
                self._done[i] = True
                self.records[i]["injected_t"] = round(self.now(), 3)  # the computation's start
                extra += f.seconds
        return extra

    def arm_stopped(self) -> bool:
        """Whether a protective stop holds the arm now (it lasts until re-enabled after its
        seconds)."""
        if self._stop is not None:
            return True
        for i, f in enumerate(self.faults):
            if f.name == "arm_stop" and not self._done[i] and self.now() >= f.t:
                self._inject(i)
                self._stop = i
                return True
        return False

    def enable(self) -> bool:
        """The controller's re-enable: refused while the stop's cause lasts."""
        if self._stop is None:
            return True
        if self.now() < self._ends.get(self._stop, 0.0):
            return False
        self.records[self._stop]["enabled_t"] = round(self.now(), 3)
        self._stop = None
        return True

    def on_grasp(self) -> None:
        """A grasp command was made: the N-th arms its grasp_slip for the next lift."""
        self.grasps += 1
        for i, f in enumerate(self.faults):
            if f.name == "grasp_slip" and not self._done[i] and f.n == self.grasps:
                self._slip = i

    def on_motion(self, elapsed_s: float, robot) -> None:
        """In a streamed motion, `elapsed_s` into it: an armed slip lets go of the block the
        fingers hold, once the lift is SLIP_AFTER_S under way."""
        if self._slip is None or elapsed_s < SLIP_AFTER_S:
            return
        i, self._slip = self._slip, None
        held = robot.held_block()
        if held is None:
            self._inject(i, skipped="nothing held at the lift")
            return
        body = self.world.blocks[held].body
        friction = self.world.p.getDynamicsInfo(body, -1)[1]
        self.world.p.changeDynamics(body, -1, lateralFriction=0.0)
        # Bullet keeps each cached contact point's friction from when it was made: drop the
        # fingers' contacts so that the next step finds them afresh, frictionless
        self.world.forget_finger_contacts(robot.body)
        self._slip_body = (body, friction, self.now() + SLIP_S)
        self._inject(i, block=held)


def _too_close(xy, others, size: float) -> bool:
    """Whether a block at xy would touch one of the blocks at `others` (their corners may
    point at it: centres closer than a block's diagonal plus a margin)."""
    return any(np.hypot(*(xy - o)) < NUDGE_CLEARANCE * size for o in others)


def _room_along(x0: float, d: float, room: float) -> float:
    """[m] how far from coordinate x0 one may go along direction component d within +/-room."""
    if abs(d) < 1e-9:
        return math.inf
    return ((room - x0) if d > 0 else (x0 + room)) / abs(d)
