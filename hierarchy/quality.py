"""Shape measures of tetrahedra: volumes, dihedral angles, similarity classes."""
import itertools

import numpy as np

from hierarchy.refine import TET_EDGES

_PERMUTATIONS = np.array(list(itertools.permutations(range(4))))  # (24, 4)


def signed_volumes(vertices, tets):
    """(T,) signed volumes; positive when (x1-x0, x2-x0, x3-x0) is right-handed."""
    x = vertices[tets]
    Dm = np.stack([x[:, 1] - x[:, 0], x[:, 2] - x[:, 0], x[:, 3] - x[:, 0]], axis=2)
    return np.linalg.det(Dm) / 6.0


def dihedral_angles(vertices, tets):
    """(T, 6) interior dihedral angles in degrees, one per edge."""
    x = vertices[tets]
    normals = []
    for i in range(4):  # outward normal of the face opposite vertex i
        a, b, c = (x[:, j] for j in range(4) if j != i)
        n = np.cross(b - a, c - a)
        n *= np.sign(np.einsum("ij,ij->i", n, a - x[:, i]))[:, None]
        normals.append(n / np.linalg.norm(n, axis=1, keepdims=True))
    angles = []
    for i, j in TET_EDGES:
        k, l = (m for m in range(4) if m not in (i, j))  # faces opposite k and l meet on edge ij
        cos = np.clip(-np.einsum("ij,ij->i", normals[k], normals[l]), -1.0, 1.0)
        angles.append(np.degrees(np.arccos(cos)))
    return np.stack(angles, axis=1)


def quality(vertices, tets):
    """(T,) mean-ratio quality 6 sqrt(2) V / l_rms^3: 1 for a regular tetrahedron."""
    x = vertices[tets]
    l2 = np.sum((x[:, TET_EDGES[:, 0]] - x[:, TET_EDGES[:, 1]]) ** 2, axis=2)
    l_rms = np.sqrt(l2.mean(axis=1))
    return 6.0 * np.sqrt(2.0) * np.abs(signed_volumes(vertices, tets)) / l_rms**3


def similarity_keys(vertices, tets, decimals=6):
    """(T, 6) canonical shape keys: equal rows <=> similar tetrahedra (mirror images included).

    The key is the lexicographically smallest, over all 24 vertex orderings, of
    the six squared edge lengths (in TET_EDGES order) divided by the largest.
    """
    x = vertices[tets]
    d2 = np.sum((x[:, :, None, :] - x[:, None, :, :]) ** 2, axis=3)  # (T, 4, 4)
    d2 /= d2.max(axis=(1, 2), keepdims=True)
    p = _PERMUTATIONS
    cand = d2[:, p[:, TET_EDGES[:, 0]], p[:, TET_EDGES[:, 1]]]  # (T, 24, 6)
    cand = np.round(cand, decimals)
    alive = np.ones(cand.shape[:2], dtype=bool)
    for k in range(6):  # keep the candidates that are smallest in component k
        col = np.where(alive, cand[:, :, k], np.inf)
        alive &= col == col.min(axis=1, keepdims=True)
    return cand[np.arange(len(tets)), alive.argmax(axis=1)]


def similarity_class_count(vertices, tets):
    return len(np.unique(similarity_keys(vertices, tets), axis=0))
