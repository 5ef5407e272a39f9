"""Settled blocks put to sleep sooner than Bullet's own timer (`sim.sleep_after_s`).

Bullet deactivates a body only after 2 s below its sleep thresholds (a constant compiled into
it), and every place wakes the tower: a standing 12-block tower costs about 1.6 ms a physics
step awake and 0.09 ms asleep, and was awake for about 3.5 s per place, a third of a match.

`Settler` checks the blocks every CHECK_S: a block whose linear and angular speeds stay under
LINEAR/ANGULAR for `after_s` has settled. A group of blocks in contact with one another (an
island, as Bullet's) is put to sleep when every block in it has settled and none touches a body
that never sleeps (a robot, the turntable): a tower, a block resting on a platform. Waking is
Bullet's own: a contact from a moving body wakes the island it touches, and a woken block is
not put back to sleep before it has settled again for `after_s`.
"""

from __future__ import annotations

import pybullet as pb

CHECK_S = 0.05  # [s] how often the blocks' speeds are read
LINEAR = 0.005  # [m/s] a settled block moves slower than this
ANGULAR = 0.05  # [rad/s] and turns slower than this


class Settler:
    """Puts settled islands of blocks to sleep; call `check()` after each physics step."""

    def __init__(self, world, after_s: float):
        self.world = world
        self.after_s = float(after_s)
        self.every = max(1, int(round(CHECK_S / world.dt)))
        self._bodies = {b.body for b in world.blocks.values()}
        self._static = {body for body in world.names
                        if body not in self._bodies and body not in world.robots.values()
                        and body != world.turntable}  # table, platforms: never move
        self.rest: dict[int, float] = dict.fromkeys(self._bodies, 0.0)  # [s] settled for
        self.asleep: set[int] = set()  # put to sleep by us, not moved since
        self.slept = 0  # [1] islands put to sleep (statistics)
        self._count = 0

    def check(self) -> None:
        self._count += 1
        if self._count % self.every:
            return
        p, dt = self.world.p, self.every * self.world.dt
        for body in self._bodies:
            v, w = p.getBaseVelocity(body)
            if max(map(abs, v)) < LINEAR and max(map(abs, w)) < ANGULAR:
                self.rest[body] += dt
            else:
                self.rest[body] = 0.0
                self.asleep.discard(body)
        for island in self._islands():
            if island is not None and not island <= self.asleep:
                for body in island:
                    p.changeDynamics(body, -1, activationState=pb.ACTIVATION_STATE_SLEEP)
                self.asleep |= island
                self.slept += 1

    def woken(self, body: int) -> None:
        """`body` was woken from outside (a teleport, a push): it must settle afresh."""
        if body in self.rest:
            self.rest[body] = 0.0
            self.asleep.discard(body)

    def _islands(self):
        """Each group of settled blocks in contact that may sleep (None for one that may not)."""
        p = self.world.p
        seen: set[int] = set()
        for start in self._bodies:
            if start in seen or start in self.asleep or self.rest[start] < self.after_s:
                continue  # an island we put to sleep is not walked again until it moves
            island, todo, ok = set(), [start], True
            while todo:
                body = todo.pop()
                if body in island:
                    continue
                island.add(body)
                for cp in p.getContactPoints(bodyA=body):
                    other = cp[2]
                    if other in self._static:
                        continue
                    if other not in self._bodies or self.rest[other] < self.after_s:
                        ok = False  # touches a robot, the turntable, or a block still moving
                    elif other not in island:
                        todo.append(other)
            seen |= island
            yield island if ok else None
