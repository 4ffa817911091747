"""Closed test tubes: a capped loft through stacked rings, and a tube that zigzags so that any fit folds."""

from __future__ import annotations

import numpy as np
import trimesh


def capped_loft(rings) -> trimesh.Trimesh:
    """A closed mesh through stacked rings (K, M, 3), each end capped with a fan from its centroid."""
    rings = np.asarray(rings, dtype=float)
    k, m = rings.shape[:2]
    verts = np.concatenate([rings.reshape(-1, 3), rings[[0, -1]].mean(axis=1)])
    j = np.arange(m)
    faces = []
    for r in range(k - 1):
        a, b = r * m + j, r * m + (j + 1) % m
        faces += [np.stack([a, b, b + m], -1), np.stack([a, b + m, a + m], -1)]
    faces += [np.stack([np.full(m, k * m), (j + 1) % m, j], -1),
              np.stack([np.full(m, k * m + 1), (k - 1) * m + j, (k - 1) * m + (j + 1) % m], -1)]
    mesh = trimesh.Trimesh(verts, np.concatenate(faces))
    if mesh.volume < 0:
        mesh.invert()
    return mesh


def circle(z, r=5.0, cx=0.0, n=32):
    t = 2 * np.pi * np.arange(n) / n
    return np.stack([cx + r * np.cos(t), r * np.sin(t), np.full(n, z)], -1)


def zigzag_tube() -> trimesh.Trimesh:
    """A closed tube of radius 5 mm whose section jumps 30 mm sideways (6 radii) every 10 mm along z."""
    return capped_loft([circle(z, cx=30.0 * ((z // 10) % 2)) for z in np.arange(0.0, 41.0, 2.0)])
