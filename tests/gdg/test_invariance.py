"""Rigid-motion robustness of the descriptor: the network is not invariant by construction (the positional MLP
sees raw xyz, the kernel directions are fixed, the cylindrical grid is centred on the ego), so an untrained
model separates a moved scene from a different one only weakly (about half the places). Training 400 tuples with
moved views as positives must make a scene rotated about z and translated land closer to the original than any
other place."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import torch

from gspr.gdg.describe import describe_scene
from gspr.gdg.loss import tuple_loss
from gspr.gdg.model import GDGModel
from gspr.gdg.synthetic import rotate_translate
from gspr.gdg.voxelize import voxelize

from .conftest import SMALL_VOXELS, TINY

PLACES = [(40.0, 40.0), (150.0, 60.0), (260.0, 40.0), (60.0, 160.0), (160.0, 160.0), (250.0, 150.0), (60.0, 260.0),
          (150.0, 255.0), (255.0, 255.0)]
#: 1024 rows -> 256 -> 64 points: fewer surviving points make the random pooling too noisy to learn from; the
#: descriptors average 4 pooling draws, as the shipped preset does (one draw's subset moves a distance a lot).
MODEL = dataclasses.replace(TINY, points=1024, voxel=SMALL_VOXELS, pool_draws=4)
STEPS = 400
LEARNING_RATE = 3e-4


def moved_views(world, place, count, rng):
    x, y = place
    out = []
    for _ in range(count):
        dx, dy = rng.uniform(-2.0, 2.0, 2)
        yaw = 0.4 + rng.uniform(-0.5, 0.5)
        out.append(voxelize(world.scene_at(x + dx, y + dy, yaw, seed=int(rng.integers(1 << 30))), SMALL_VOXELS).rows[: MODEL.points])
    return out


@pytest.mark.long
def test_trained_descriptor_robust_to_rotation_and_translation(world):
    rng = np.random.default_rng(0)
    views = [moved_views(world, p, 5, rng) for p in PLACES]
    torch.manual_seed(0)
    model = GDGModel(MODEL)
    opt = torch.optim.Adam(model.parameters(), lr=LEARNING_RATE)
    for step in range(STEPS):
        q = int(rng.integers(len(PLACES)))
        others = [i for i in range(len(PLACES)) if i != q]
        pick = rng.choice(5, size=3, replace=False)
        rows = [views[q][pick[0]], views[q][pick[1]], views[q][pick[2]]]
        rows += [views[i][int(rng.integers(5))] for i in rng.choice(others, size=6, replace=True)]
        model.train()
        opt.zero_grad()
        loss = tuple_loss(model(torch.from_numpy(np.stack(rows)), torch.Generator().manual_seed(step)), 2)
        loss.backward()
        opt.step()

    close, far = [], []
    for i, (x, y) in enumerate(PLACES):
        scene = world.scene_at(x, y, 0.4, seed=10_000 + i)  # a view not used in training
        moved = rotate_translate(scene, np.radians(25.0), (1.5, -1.0, 0.0))
        d0 = describe_scene(scene, model)
        close.append(float(np.linalg.norm(d0 - describe_scene(moved, model))))
        far.append(min(float(np.linalg.norm(d0 - describe_scene(world.scene_at(ox, oy, 0.4, seed=20_000 + j), model)))
                       for j, (ox, oy) in enumerate(PLACES) if j != i))
    print(f"moved-scene distances {np.round(close, 3)}; nearest other place {np.round(far, 3)}")
    # measured (seed 0, 4 pooling draws): moved 0.20-0.83, median 0.43; nearest other place 0.60-0.93, median 0.81;
    # 8 of 9 closer (one pooling draw and 300 steps gave 6 of 9 once the pooling seed changed)
    assert np.mean(np.array(close) < np.array(far)) >= 7 / 9
    assert np.median(close) < 0.8 * np.median(far)
