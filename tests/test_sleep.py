"""Settled blocks put to sleep early (`sim.sleep_after_s`, app.backends.sim.sleep): a settled
tower falls asleep within the stated time, a touch wakes it, a block placed on a sleeping tower
settles as it does without the early sleep, and what touches a robot or the turntable never
sleeps. A body asleep does not integrate: its pose stays bit for bit the same."""

from __future__ import annotations

import numpy as np
import pybullet as pb
import pytest

from app.backends.sim import SimWorld, layout
from app.backends.sim.sleep import CHECK_S
from settings import load_settings

LEVELS = 5


def _world(after_s: float) -> SimWorld:
    s = load_settings(cli={"team": "blue", "seed": 1, "opponent": "absent"},
                      overrides=[f"sim.sleep_after_s={after_s}"])
    return SimWorld(s, opponent=False)


def _tower(w: SimWorld, levels: int = LEVELS) -> list[str]:
    cx, cy = layout.goal_platform_xy(w.arena, "blue")
    rng = np.random.default_rng(0)
    names = [n for n in w.blocks if n.endswith("_dynamic")][:levels]
    for k, name in enumerate(names):
        T = np.eye(4)
        T[:3, 3] = (cx + rng.normal(0, 0.002), cy + rng.normal(0, 0.002),
                    w.goal_top["blue"] + 0.025 + 0.05 * k + 1e-4)
        w.place_block(name, T)
    return names


def _still(w: SimWorld, names, steps: int = 24) -> bool:
    before = {n: w.block_pose(n).copy() for n in names}
    w.step(steps)
    return all(np.array_equal(w.block_pose(n), before[n]) for n in names)


def _seconds_to_sleep(w: SimWorld, names, limit_s: float = 3.0) -> float | None:
    t0 = w.t
    while w.t - t0 < limit_s:
        if _still(w, names):
            return w.t - t0
    return None


def test_a_settled_tower_sleeps_within_its_time_and_a_touch_wakes_it():
    with _world(0.25) as w:
        names = _tower(w)
        asleep_after = _seconds_to_sleep(w, names)
        # settling (about 0.2 s) + 0.25 s + one check + the 0.1 s look of _still
        assert asleep_after is not None and asleep_after <= 0.25 + 0.3 + CHECK_S + 0.1
        assert _still(w, names, 240)  # and stays asleep
        top = w.blocks[names[-1]].body
        w.p.applyExternalForce(top, -1, (3.0, 0, 0), w.block_pose(names[-1])[:3, 3].tolist(),
                               pb.WORLD_FRAME)
        assert _still(w, names, 6)  # a force is no contact: Bullet leaves a sleeper asleep
        extra = [n for n in w.blocks if n.endswith("_dynamic")][LEVELS]
        T = w.block_pose(names[-1]).copy()
        T[2, 3] += 0.05 + 0.002
        w.place_block(extra, T)  # a moving body lands on the top
        assert not _still(w, names, 12)  # woken, as Bullet wakes an island on contact
        assert _seconds_to_sleep(w, names) is not None  # and settles again


def test_bullets_own_timer_is_slower():
    with _world(0.0) as w:
        names = _tower(w)
        assert _seconds_to_sleep(w, names, limit_s=1.5) is None


def _placed_on_top(after_s: float) -> np.ndarray:
    with _world(after_s) as w:
        names = _tower(w)
        w.step(240)  # asleep with the early sleep, awake without
        extra = [n for n in w.blocks if n.endswith("_dynamic")][LEVELS]
        cx, cy = layout.goal_platform_xy(w.arena, "blue")
        T = np.eye(4)
        T[:3, 3] = (cx + 0.002, cy - 0.001, w.goal_top["blue"] + 0.025 + 0.05 * LEVELS + 0.003)
        w.place_block(extra, T)  # dropped 3 mm onto the top, as a release does
        w.step(720)
        return np.array([w.block_pose(n)[:3, 3] for n in names + [extra]])


def test_a_block_placed_on_a_sleeping_tower_settles_as_without_the_early_sleep():
    early, bullet = _placed_on_top(0.25), _placed_on_top(0.0)
    assert np.abs(early - bullet).max() < 0.5e-3  # [m] the bound of the speed issue


def test_blocks_on_the_turntable_never_sleep():
    with _world(0.25) as w:
        on_table = [n for n in w.blocks if n.endswith("_dynamic")][:3]
        w.step(240)
        assert not _still(w, on_table)  # they ride the turning disk
        assert not any(w.blocks[n].body in w.settler.asleep for n in on_table)


@pytest.mark.parametrize("after_s", [0.25])
def test_static_blocks_at_rest_on_their_platform_sleep(after_s):
    with _world(after_s) as w:
        statics = [n for n in w.blocks if n.endswith("_static")]
        w.step(int(0.6 / w.dt))
        assert all(w.blocks[n].body in w.settler.asleep for n in statics)
