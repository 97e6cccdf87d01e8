"""Patchy grip: the floor's friction varies from tile to tile as a seeded log-normal field, and
the world gives each foot the friction of the tile under it."""

from __future__ import annotations

import math

import numpy as np
import pytest

from foundation.params import load_robot
from mav_sim_stub.physics.terrain import Terrain
from mav_sim_stub.physics.world import MujocoVehicle, StartPose

THETA1 = math.radians(30.0)


def _tile_centres(t: Terrain, n: int) -> np.ndarray:
    k = np.arange(n)
    x, y = np.meshgrid((k + 0.5) * t.friction_patch_m - t.size_m, (k + 0.5) * t.friction_patch_m - t.size_m)
    return np.column_stack([x.ravel(), y.ravel()])


def test_a_uniform_floor_has_one_friction_everywhere():
    t = Terrain(friction=0.7)
    assert not t.patchy
    assert np.all(t.friction_at(np.array([[0.0, 0.0], [1.3, -2.0]])) == 0.7)


def test_the_patch_field_is_log_normal_about_the_floors_friction_and_seeded():
    t = Terrain(friction=0.8, size_m=2.5, friction_patch_sigma=0.3, friction_patch_seed=4)
    mu = t.friction_at(_tile_centres(t, 50))
    logs = np.log(mu / 0.8)
    assert abs(np.median(logs)) < 0.03 and np.std(logs) == pytest.approx(0.3, rel=0.08)
    # one value over a tile, another on the next; the same seed gives the same floor
    a = t.friction_at(np.array([[0.01, 0.01], [0.09, 0.09], [0.11, 0.01]]))
    assert a[0] == a[1] and a[0] != a[2]
    same = Terrain(friction=0.8, size_m=2.5, friction_patch_sigma=0.3, friction_patch_seed=4)
    other = Terrain(friction=0.8, size_m=2.5, friction_patch_sigma=0.3, friction_patch_seed=5)
    assert np.array_equal(same.friction_at(_tile_centres(t, 50)), mu)
    assert not np.allclose(other.friction_at(_tile_centres(t, 50)), mu)


@pytest.mark.parametrize("kw", [{"friction_patch_sigma": -0.1}, {"friction_patch_sigma": math.nan},
                                {"friction_patch_sigma": 2.5}, {"friction_patch_m": 0.0}])
def test_a_bad_patch_field_is_refused(kw):
    with pytest.raises(ValueError, match="friction_patch"):
        Terrain(**kw)


def test_each_foot_gets_the_grip_of_the_tile_under_it():
    robot = load_robot()
    t = Terrain(friction=0.8, size_m=2.5, friction_patch_sigma=0.5, friction_patch_seed=2)
    v = MujocoVehicle(robot, StartPose.standing(robot, THETA1), terrain=t)
    feet, ground = v._ix.foot_geom, v._ix.ground_geom
    assert np.all(v.model.geom_priority[feet] > v.model.geom_priority[ground])   # the feet's friction decides
    v.step(0.01)
    under = t.friction_at(v.data.site_xpos[v._ix.foot_site, :2])
    assert np.array_equal(v.model.geom_friction[feet, 0], under)
    assert len(set(under.round(6))) == 4                # four feet on four tiles of their own
    v.step(0.01)
    checked = 0
    for c in v.data.contact[:v.data.ncon]:              # the contacts carry the feet's friction
        pair = {int(c.geom1), int(c.geom2)}
        if ground in pair and pair & set(feet.tolist()):
            foot = (pair - {ground}).pop()
            assert c.friction[0] == pytest.approx(v.model.geom_friction[foot, 0])
            checked += 1
    assert checked >= 4
    plain = MujocoVehicle(robot, StartPose.standing(robot, THETA1), terrain=Terrain(friction=0.8))
    plain.step(0.01)
    assert np.all(plain.model.geom_priority[feet] < plain.model.geom_priority[ground])


def test_the_tiles_under_points_are_the_ones_their_grip_comes_from():
    t = Terrain(friction=0.8, size_m=2.5, friction_patch_sigma=0.5, friction_patch_seed=3)
    rng = np.random.default_rng(0)
    pts = rng.uniform(-3.0, 3.0, size=(400, 2))            # some beyond the patch: its edge tiles
    tiles = t.patch_tiles(pts)
    mu = t.friction_at(pts)
    by_tile: dict = {}
    for k in range(len(pts)):
        by_tile.setdefault(tiles[2 * k:2 * k + 2], set()).add(float(mu[k]))
    assert all(len(v) == 1 for v in by_tile.values())     # one grip per tile
    assert len({next(iter(v)) for v in by_tile.values()}) == len(by_tile)   # another on each other tile


def test_a_foot_moved_onto_another_tile_gets_that_tiles_grip():
    robot = load_robot()
    t = Terrain(friction=0.8, size_m=2.5, friction_patch_sigma=0.5, friction_patch_seed=2)
    v = MujocoVehicle(robot, StartPose.standing(robot, THETA1), terrain=t)
    feet = v._ix.foot_geom
    v.step(0.01)
    before = v.model.geom_friction[feet, 0].copy()
    v.data.qpos[0] += 3 * t.friction_patch_m                # the robot three tiles on (north)
    v.step(0.01)        # (a step sets the grip from where its start finds the feet: the last step's end)
    under = t.friction_at(v.data.site_xpos[v._ix.foot_site, :2])
    v.step(0.01)
    assert np.array_equal(v.model.geom_friction[feet, 0], under)
    assert not np.array_equal(under, before)
