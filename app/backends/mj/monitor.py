"""The safety monitor over the MuJoCo arena: the rules of `app.backends.sim.monitor` unchanged
(joint limits, floor, contacts of the arm with anything but the block in hand, the other robot,
the other team's blocks), with its readers of the world written over MuJoCo.

`SafetyMonitor` reads PyBullet through a few methods (contact points, link boxes, joint states,
base poses, link speeds); `MjSafetyMonitor` overrides exactly those, giving MuJoCo's answers in
PyBullet's terms (object ids and link indices from `app.backends.mj.model`).
"""

from __future__ import annotations

import math

import mujoco
import numpy as np

from app.backends.mj.world import MjWorld
from app.backends.sim import layout
from app.backends.sim.monitor import FLOOR_LINKS, SafetyMonitor
from app.backends.sim.world import FINGER_JOINTS
from app.perception.rotations import up_axis
from motion import panda


class MjSafetyMonitor(SafetyMonitor):
    """Watches one team's robot in an MjWorld; the backend calls it at the control rate."""

    def __init__(self, world: MjWorld, team: str, floor_z: float, joint_margin: float = 0.0):
        # the parent's state, without its PyBullet readers
        self.world = world
        self.body = world.robots[team]
        self.floor_z = floor_z  # [m] world z
        self.margin = joint_margin  # [rad]
        self.team = team
        self.counts = {"joint_limit": 0, "floor": 0, "contact": 0, "robot": 0, "foreign_block": 0}
        self.events = []
        self._active = set()
        self._block_bodies = {b.body for b in world.blocks.values()}
        self._robots = {body: t for t, body in world.robots.items() if t != team}
        a = world.arena
        other = [t for t in layout.TEAMS if t != team][0]
        self._foreign_xy = [layout.static_platform_xy(a, other), layout.goal_platform_xy(a, other)]
        self._team_of = {body: t for t, body in world.robots.items()}
        m = world.model
        # per floor link: its collision geoms, their vertices in the body frame, their boxes
        self._geoms = {}
        self._points = {}
        for link in FLOOR_LINKS:
            b = world.arms[team].bodies[link]
            geoms = [g for g in range(m.ngeom) if m.geom_bodyid[g] == b and m.geom_contype[g]]
            self._geoms[link] = geoms
            self._points[link] = np.concatenate([_mesh_points(m, g) for g in geoms])

    # -- readers (PyBullet's in the parent) --------------------------------------------------

    def _contact_points(self):
        return self.world.contacts_of(self.body)

    def _contacts_of(self, bodyA: int):
        return self.world.contacts_of(bodyA)

    def _base_pose(self, obj: int):
        b = self.world._block_of_object[obj]
        d = self.world.data
        return tuple(d.xpos[b.mj_body]), tuple(d.xquat[b.mj_body])

    def _joint_states(self, body: int, joints=FINGER_JOINTS):
        return self.world.finger_states(self._team_of[body])

    def _aabb(self, link: int):
        """The floor check's first look (PyBullet: the padded AABB); only its lower z is read,
        here the exact lowest vertex (a few hundred per link: cheap)."""
        return (0.0, 0.0, self.lowest_point(link)), (0.0, 0.0, 0.0)

    def lowest_point(self, link: int) -> float:
        """[m] world z of the link's lowest collision-mesh vertex."""
        T = self.world.link_pose(self.team, link)
        return float((self._points[link] @ T[2, :3]).min() + T[2, 3])

    def _link_speed(self, body: int, link: int) -> float:
        if link < 0:
            return 0.0
        w = self.world
        v, _ = w.body_velocity(w.arms[self._team_of[body]].bodies[link])
        return float(np.linalg.norm(v))

    def block_in_hand(self, block: int) -> str:
        w = self.world
        T_tcp = w.link_pose(self.team, 8)
        T_tcp[:3, 3] += T_tcp[:3, 2] * panda.TCP_D
        b = w._block_of_object[block]
        T = w.block_pose(b.name)
        x, y, z = 1000 * (T[:3, 3] - T_tcp[:3, 3]) @ T_tcp[:3, :3]
        tilt = math.degrees(up_axis(T[:3, :3])[2])
        width = sum(s[0] for s in w.finger_states(self.team))
        return (f"centre at TCP ({x:.0f}, {y:.0f}, {z:.0f}) mm, tilted {tilt:.0f} deg, "
                f"fingers {1000 * width:.0f} mm")


def _mesh_points(m: mujoco.MjModel, g: int) -> np.ndarray:
    """(N, 3) a mesh geom's vertices in its body's frame."""
    mesh = m.geom_dataid[g]
    start, n = m.mesh_vertadr[mesh], m.mesh_vertnum[mesh]
    v = m.mesh_vert[start:start + n]
    R = np.zeros(9)
    mujoco.mju_quat2Mat(R, m.geom_quat[g])
    return v @ R.reshape(3, 3).T + m.geom_pos[g]
