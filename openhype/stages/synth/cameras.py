"""Camera placement for the synthetic room.

Convention: cameras stand on a ring around the table (radius 1.9-2.7 m, heights 0.9-2.1 m, all
inside the room and clear of the furniture) and look at a jittered point over the furniture, with
the world z axis as "up". Training cameras take evenly spaced azimuths, test cameras the azimuths
half-way between them with their own heights, so no test camera repeats a training camera.
Returned poses are `Camera`s in the OpenCV convention (x right, y down, z forward).
"""

from __future__ import annotations

import numpy as np
import torch

from representations.base import Camera

RING_RADIUS = (1.9, 2.7)
HEIGHT = (0.9, 2.1)
MIN_SEPARATION = 0.1  # metres between any test and any training camera centre


def look_at(position: np.ndarray, target: np.ndarray, up: np.ndarray = np.array([0.0, 0.0, 1.0])) -> np.ndarray:
    """(4, 4) OpenCV camera-to-world matrix at `position (3,)` looking at `target (3,)`."""
    forward = target - position
    forward = forward / np.linalg.norm(forward)
    right = np.cross(forward, up)
    right = right / np.linalg.norm(right)
    down = np.cross(forward, right)
    c2w = np.eye(4)
    c2w[:3, 0], c2w[:3, 1], c2w[:3, 2], c2w[:3, 3] = right, down, forward, position
    return c2w


def _ring_poses(azimuths: np.ndarray, rng: np.random.Generator) -> list[np.ndarray]:
    poses = []
    for azimuth in azimuths:
        radius = rng.uniform(*RING_RADIUS)
        position = np.array([radius * np.cos(azimuth), radius * np.sin(azimuth), rng.uniform(*HEIGHT)])
        target = np.array([rng.uniform(-0.45, 0.45), rng.uniform(-0.35, 0.35), rng.uniform(0.35, 0.85)])
        poses.append(look_at(position, target))
    return poses


def make_cameras(train_views: int, test_views: int, width: int, height: int,
                 horizontal_fov_deg: float, seed: int) -> tuple[list[Camera], list[Camera]]:
    """Training and test cameras, deterministic for a seed."""
    rng = np.random.default_rng(seed)
    focal = float(width / (2.0 * np.tan(np.radians(horizontal_fov_deg) / 2.0)))
    phase = rng.uniform(0.0, 2.0 * np.pi)
    train_azimuths = phase + 2.0 * np.pi * (np.arange(train_views) + rng.uniform(-0.2, 0.2, train_views)) / train_views
    test_azimuths = phase + 2.0 * np.pi * (np.arange(test_views) + 0.5) / test_views
    train = _ring_poses(train_azimuths, rng)
    test = _ring_poses(test_azimuths, rng)
    train_centres = np.array([p[:3, 3] for p in train])
    for index, pose in enumerate(test):
        # A test azimuth can coincide with a training one when test_views > train_views: move it.
        while np.linalg.norm(train_centres - pose[:3, 3], axis=1).min() < MIN_SEPARATION:
            pose = _ring_poses(np.array([test_azimuths[index] + rng.uniform(-0.1, 0.1)]), rng)[0]
        test[index] = pose

    def camera(pose: np.ndarray) -> Camera:
        return Camera(focal, focal, width / 2.0, height / 2.0, width, height,
                      torch.tensor(pose, dtype=torch.float32))

    return [camera(p) for p in train], [camera(p) for p in test]
