"""Tests of the tetrahedral hierarchy (docs/method.md).

Every test states its exact expected answer in its docstring. The tolerances
are tied to float64 round-off (machine epsilon 2.2e-16):

- ROUNDOFF_REL = 1e-12 for relative comparisons of volumes, areas and lengths.
  A 3x3 determinant or a cross product loses at most a few ulps to
  cancellation on the well-shaped tetrahedra used here, and a pairwise sum of
  up to ~2e5 terms adds about log2(2e5) ~ 18 ulps: together well under 1e-13,
  so 1e-12 leaves a margin of 10x and still catches any real error (the
  smallest tetrahedron used is 1/8^3 of its root, a relative change of 1).
- ROUNDOFF_ABS = 1e-12 m for positions on bodies of size ~1 m: the vertex
  positions are sums and midpoints of coordinates <= 1.5 m, each exact to an
  ulp (3.3e-16 m).
"""
import itertools
import time

import numpy as np
import pytest
import trimesh

from hierarchy.mesh import MeshError, box_mesh, load_surface, orient_positive, voxelized_mesh, winding_number
from hierarchy.quality import dihedral_angles, quality, signed_volumes, similarity_class_count, similarity_keys
from hierarchy.refine import refine_red, unique_edges
from hierarchy.tree import (TET_FACES, barycentric, build_hierarchy, estimate_tet_count, face_keys, surface_samples,
                            validate_tet_mesh)
from sim.surface import embedded_positions

pytestmark = pytest.mark.fast   # make test-fast

ROUNDOFF_REL = 1e-12
ROUNDOFF_ABS = 1e-12

# A box of non-cubic cells (0.5 x 0.4 x 0.3 m), so nothing below is exact by luck of dyadic numbers.
BOX_CELLS = (3, 2, 2)
BOX_SIZE = (1.5, 0.8, 0.6)


# ---------------------------------------------------------------------------
# Shared hierarchies (module scope: each is built once).

@pytest.fixture(scope="module")
def kuhn_box():
    """Kuhn box, 72 level-0 tets, 4 levels (36864 finest tets)."""
    vertices, tets = box_mesh(BOX_CELLS, BOX_SIZE)
    return build_hierarchy(vertices, tets, 4)


@pytest.fixture(scope="module")
def five_box():
    """The paper's 5-per-cube box, 2x2x2 cubes (mirrored neighbours), 4 levels."""
    vertices, tets = box_mesh((2, 2, 2), (1.0, 1.0, 1.0), cube_split="five")
    return build_hierarchy(vertices, tets, 4)


@pytest.fixture(scope="module")
def icosphere():
    """Unit-radius icosphere (1280 triangles, vertices on the unit sphere)."""
    return trimesh.creation.icosphere(subdivisions=3, radius=1.0)


@pytest.fixture(scope="module")
def ball(icosphere):
    """The icosphere voxelized at radius/pitch = 5 (2910 tets), 3 levels, surface embedded."""
    vertices, tets, surface = voxelized_mesh(icosphere, pitch=0.2)
    return build_hierarchy(vertices, tets, 3, surface_mesh=surface)


@pytest.fixture(scope="module", params=["kuhn_box", "five_box", "ball"])
def tree(request):
    return request.getfixturevalue(request.param)


def regular_tet():
    return np.array([[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [0.5, np.sqrt(3) / 2, 0.0],
                     [0.5, np.sqrt(3) / 6, np.sqrt(2.0 / 3.0)]])


def random_well_shaped_tet(seed):
    """A regular tetrahedron of edge 1 with every corner moved by N(0, 0.15^2) per axis."""
    rng = np.random.default_rng(seed)
    return regular_tet() + 0.15 * rng.standard_normal((4, 3))


def level_faces(tree, level):
    """(T, 4, 3) vertex indices of the faces (TET_FACES order) of one level's tets."""
    return tree.level_tets(level)[:, TET_FACES]


def face_area_vectors(x, faces):
    """(..., 3) area-weighted normals 0.5 (b - a) x (c - a) of faces (..., 3) of positions x."""
    a, b, c = x[faces[..., 0]], x[faces[..., 1]], x[faces[..., 2]]
    return 0.5 * np.cross(b - a, c - a)


def box_surface_area(size):
    lx, ly, lz = size
    return 2.0 * (lx * ly + ly * lz + lx * lz)


# ---------------------------------------------------------------------------
# Tree layout, volumes, orientation.

def test_level_layout_is_consistent(tree):
    """Level l holds exactly 8^l T0 tets in rows [start[l], start[l] + count[l]), start[0] = 0,
    starts are the running sums of counts, tet_level is l on those rows, and the total equals
    estimate_tet_count(T0, L) = T0 (8^L - 1) / 7."""
    t0 = tree.level_tet_count[0]
    levels = tree.level_count
    np.testing.assert_array_equal(tree.level_tet_count, t0 * 8 ** np.arange(levels))
    np.testing.assert_array_equal(tree.level_tet_start, np.concatenate([[0], np.cumsum(tree.level_tet_count)[:-1]]))
    assert tree.tet_count == estimate_tet_count(t0, levels) == tree.level_tet_count.sum()
    for level in range(levels):
        start, count = tree.level_tet_start[level], tree.level_tet_count[level]
        assert np.all(tree.tet_level[start:start + count] == level)
        assert len(tree.level_tets(level)) == count
    for name in ("tet_vertices", "tet_rest_volume", "tet_Dm_inv", "tet_surface_faces", "tet_parent", "tet_first_child"):
        assert len(getattr(tree, name)) == tree.tet_count, name


def test_parent_and_first_child_are_consistent(tree):
    """Level-0 tets have parent -1, finest tets first_child -1; for every other tet t, its
    children are rows first_child[t] .. + 8 of level(t) + 1 and each has parent t; the
    first_child rows of one level are 8 apart, so every tet of level l + 1 has exactly one
    parent; descendants(t, l) is the 8^(l - level(t)) rows reached by following first_child."""
    level0 = slice(0, tree.level_tet_count[0])
    assert np.all(tree.tet_parent[level0] == -1)
    finest = tree.tet_level == tree.finest_level
    assert np.all(tree.tet_first_child[finest] == -1)
    coarse = np.flatnonzero(~finest)
    children = tree.tet_first_child[coarse][:, None] + np.arange(8)  # (C, 8)
    assert np.all(tree.tet_parent[children] == coarse[:, None])
    assert np.all(tree.tet_level[children] == tree.tet_level[coarse][:, None] + 1)
    for level in range(tree.finest_level):
        start, count = tree.level_tet_start[level], tree.level_tet_count[level]
        first = tree.tet_first_child[start:start + count]
        assert first[0] == tree.level_tet_start[level + 1] and np.all(np.diff(first) == 8)
    # Every non-root tet is a child of its parent at position (row - first_child) in 0..7.
    rest = np.flatnonzero(tree.tet_level > 0)
    offset = rest - tree.tet_first_child[tree.tet_parent[rest]]
    assert np.all((offset >= 0) & (offset < 8))
    # descendants() is the set reached by following first_child down to each level.
    for t in (0, tree.level_tet_count[0] - 1):
        rows = np.array([t])
        for level in range(1, tree.level_count):
            rows = (tree.tet_first_child[rows][:, None] + np.arange(8)).reshape(-1)
            start, stop = tree.descendants(t, level)
            np.testing.assert_array_equal(np.sort(rows), np.arange(start, stop))


def test_children_are_bey_subtets_of_their_parent(tree):
    """Each child's corners have barycentric coordinates in its parent equal to 0, 1/2 or 1
    (the parent's corners and edge midpoints), up to ROUNDOFF_ABS; the 8 children use all
    10 of those points."""
    coarse = np.flatnonzero(tree.tet_level < tree.finest_level)
    children = tree.tet_first_child[coarse][:, None] + np.arange(8)
    x = tree.vertex_rest
    child_corners = x[tree.tet_vertices[children]]  # (C, 8, 4, 3)
    parent_corners = x[tree.tet_vertices[coarse]][:, None, None]  # (C, 1, 1, 4, 3)
    bary = barycentric(child_corners, np.broadcast_to(parent_corners, child_corners.shape[:3] + (4, 3)))
    assert np.abs(2.0 * bary - np.round(2.0 * bary)).max() < ROUNDOFF_ABS
    halves = np.round(2.0 * bary).astype(int).reshape(len(coarse), 32, 4)  # entries 0, 1, 2
    codes = np.sort(halves @ np.array([27, 9, 3, 1]), axis=1)  # one base-3 code per point
    assert np.all(1 + (np.diff(codes, axis=1) != 0).sum(axis=1) == 10)


def test_child_volume_is_an_eighth_of_the_parent(tree):
    """tet_rest_volume[child] == tet_rest_volume[parent] / 8 exactly (rtol ROUNDOFF_REL),
    and tet_rest_volume equals the signed volume of tet_vertices at rest."""
    np.testing.assert_allclose(tree.tet_rest_volume, signed_volumes(tree.vertex_rest, tree.tet_vertices),
                               rtol=ROUNDOFF_REL, atol=0)
    rest = tree.tet_level > 0
    np.testing.assert_allclose(tree.tet_rest_volume[rest], tree.tet_rest_volume[tree.tet_parent[rest]] / 8.0,
                               rtol=ROUNDOFF_REL, atol=0)


def test_every_level_sums_to_the_body_volume(tree):
    """The volumes of each level sum to the level-0 volume (rtol ROUNDOFF_REL); for the boxes
    that is the box's Lx Ly Lz (1.5*0.8*0.6 = 0.72 m^3 and 1 m^3)."""
    start, count = tree.level_tet_start, tree.level_tet_count
    sums = np.array([tree.tet_rest_volume[s:s + c].sum() for s, c in zip(start, count)])
    np.testing.assert_allclose(sums, sums[0], rtol=ROUNDOFF_REL, atol=0)
    if tree.surface is None:  # a box: the exact volume is known
        extent = tree.vertex_rest.max(axis=0) - tree.vertex_rest.min(axis=0)
        np.testing.assert_allclose(sums[0], np.prod(extent), rtol=ROUNDOFF_REL)


def test_every_tet_is_positively_oriented(tree):
    """det(Dm) > 0 for every tet of every level, and none degenerates: quality >= 0.5 everywhere
    (measured minima: 0.5387 for Kuhn tets of 0.5 x 0.4 x 0.3 cells, 0.5697 for the five
    split, 0.6573 for the ball's cubic Kuhn tets)."""
    volumes = signed_volumes(tree.vertex_rest, tree.tet_vertices)
    assert np.all(volumes > 0)
    assert np.all(tree.tet_rest_volume > 0)
    assert quality(tree.vertex_rest, tree.tet_vertices).min() > 0.5


def test_box_volume_is_exact(kuhn_box):
    """The Kuhn box's level-0 volume is 1.5 * 0.8 * 0.6 = 0.72 m^3 (rtol ROUNDOFF_REL)."""
    volume = kuhn_box.tet_rest_volume[:kuhn_box.level_tet_count[0]].sum()
    np.testing.assert_allclose(volume, np.prod(BOX_SIZE), rtol=ROUNDOFF_REL)


# ---------------------------------------------------------------------------
# Shapes: similarity classes, dihedral angles, quality (docs/method.md).

def test_kuhn_box_keeps_one_class_and_45_degrees():
    """A Kuhn box of cubic cells: exactly 1 similarity class at each of 4 levels, dihedral
    angles in [45, 90] degrees with min exactly 45 and max exactly 90 (to 1e-10 deg: arccos
    loses ~1e-16 rad near cos = 0.7), and quality sqrt(2) (6/10)^(3/2) = 0.65727 (the Kuhn
    tet has squared edges 1,1,1,2,2,3 and volume 1/6 of the cube)."""
    vertices, tets = box_mesh((2, 2, 1), (1.0, 1.0, 0.5))
    tree = build_hierarchy(vertices, tets, 4)
    kuhn_quality = np.sqrt(2.0) * (6.0 / 10.0) ** 1.5
    for row in tree.quality_report():
        assert row["classes"] == 1, row
        assert abs(row["min_dihedral"] - 45.0) < 1e-10, row
        assert abs(row["max_dihedral"] - 90.0) < 1e-10, row
        assert abs(row["min_quality"] - kuhn_quality) < ROUNDOFF_REL, row


def _kuhn_cube_path_tets():
    """The 6 Kuhn tets of the unit cube in path order (0,0,0) -> ... -> (1,1,1), unoriented."""
    corners = np.array(list(itertools.product((0, 1), repeat=3)), dtype=np.float64)
    tets = []
    for axes in itertools.permutations(range(3)):
        corner, path = np.zeros(3, dtype=int), [0]
        for a in axes:
            corner[a] += 1
            path.append(corner[0] * 4 + corner[1] * 2 + corner[2])
        tets.append(path)
    return corners, np.array(tets)


def _classes_per_level(vertices, tets, levels):
    counts = []
    for _ in range(levels):
        counts.append(similarity_class_count(vertices, tets))
        vertices, tets, _ = refine_red(vertices, tets)
    return counts


def test_orientation_swap_1_3_is_what_keeps_kuhn_at_one_class():
    """Half the 6 Kuhn path tets are negative. orient_positive's swap of vertices 1 and 3
    keeps refinement at 1 class per level for 4 levels ([1, 1, 1, 1]); the control, swapping
    2 and 3 instead, gives [1, 3, 3, 3], so the 1 <-> 3 choice is what the 1-class result
    rests on (and this test can fail)."""
    corners, tets = _kuhn_cube_path_tets()
    negative = signed_volumes(corners, tets) < 0
    assert negative.sum() == 3
    swapped_13 = orient_positive(corners, tets)
    np.testing.assert_array_equal(swapped_13[negative], tets[negative][:, [0, 3, 2, 1]])
    assert _classes_per_level(corners, swapped_13, 4) == [1, 1, 1, 1]
    swapped_23 = tets.copy()
    swapped_23[negative] = tets[negative][:, [0, 1, 3, 2]]
    assert np.all(signed_volumes(corners, swapped_23) > 0)
    assert _classes_per_level(corners, swapped_23, 4) == [1, 3, 3, 3]


def test_five_per_cube_box_gives_the_papers_five_classes(five_box):
    """cube_split="five": level 0 has 2 classes (the regular centre tet and the corner tet),
    every level 1..4 exactly 5, and the union over levels 0..4 is still 5 (both level-0 shapes
    recur). Minimum quality at levels >= 1 is that of the tet with squared edges
    1,1,2,2,2,3 (cube edge 1) and volume 1/6: sqrt(2) (6/11)^(3/2) = 0.569709 (the paper's
    ~0.57); min dihedral angle arccos(sqrt(2/3)) = 35.26439 deg, max 90 + that = 125.26439."""
    vertices, tets = box_mesh((1, 1, 1), (1.0, 1.0, 1.0), cube_split="five")
    deep = build_hierarchy(vertices, tets, 5)  # one cube suffices for shapes; levels 0..4
    report = deep.quality_report()
    assert [row["classes"] for row in report] == [2, 5, 5, 5, 5]
    keys = np.concatenate([similarity_keys(deep.vertex_rest, deep.level_tets(level)) for level in range(5)])
    assert len(np.unique(keys, axis=0)) == 5
    worst = np.sqrt(2.0) * (6.0 / 11.0) ** 1.5
    min_angle = np.degrees(np.arccos(np.sqrt(2.0 / 3.0)))
    for row in report[1:]:
        assert abs(row["min_quality"] - worst) < ROUNDOFF_REL, row
        assert abs(row["min_dihedral"] - min_angle) < 1e-10, row
        assert abs(row["max_dihedral"] - (90.0 + min_angle)) < 1e-10, row
    assert abs(worst - 0.5697) < 1e-4
    # The 2x2x2 box with mirrored neighbouring cubes has the same classes at every level.
    assert [row["classes"] for row in five_box.quality_report()] == [2, 5, 5, 5]


@pytest.mark.parametrize("seed", range(5))
def test_random_tet_never_exceeds_three_classes(seed):
    """Bey 1995: red refinement in Bey's child order of any tetrahedron gives at most 3
    similarity classes per level. A seeded random well-shaped tet (quality > 0.6) has 1 class at
    level 0 and <= 3 at levels 1..3, the union over levels 1..3 is <= 3 too (the same shapes
    recur), and the minimum quality of levels 2 and 3 equals that of level 1 (rtol ROUNDOFF_REL)."""
    x = random_well_shaped_tet(seed)
    tets = np.array([[0, 1, 2, 3]])
    assert quality(x, orient_positive(x, tets))[0] > 0.6
    tree = build_hierarchy(x, tets, 4)
    report = tree.quality_report()
    assert report[0]["classes"] == 1
    assert all(row["classes"] <= 3 for row in report), report
    keys = np.concatenate([similarity_keys(tree.vertex_rest, tree.level_tets(level)) for level in (1, 2, 3)])
    assert len(np.unique(keys, axis=0)) <= 3
    for row in report[2:]:
        assert abs(row["min_quality"] - report[1]["min_quality"]) < ROUNDOFF_REL * report[1]["min_quality"]


def test_dihedral_angles_of_known_tets():
    """Control for the measures: the regular tet has all six dihedral angles arccos(1/3) =
    70.528779 deg and quality 1, the unit corner tet (0, e1, e2, e3) has three 90 deg angles
    and three arccos(1/sqrt(3)) = 54.735610 deg."""
    x = regular_tet()
    np.testing.assert_allclose(dihedral_angles(x, np.array([[0, 1, 2, 3]])), np.degrees(np.arccos(1 / 3)), atol=1e-10)
    np.testing.assert_allclose(quality(x, np.array([[0, 1, 2, 3]])), 1.0, rtol=ROUNDOFF_REL)
    corner = np.array([[0.0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1]])
    angles = np.sort(dihedral_angles(corner, np.array([[0, 1, 2, 3]]))[0])
    np.testing.assert_allclose(angles, [np.degrees(np.arccos(1 / np.sqrt(3)))] * 3 + [90.0] * 3, atol=1e-10)


# ---------------------------------------------------------------------------
# Conformity and the body surface.

def test_faces_are_shared_by_at_most_two_tets(tree):
    """At every level each face appears once (body surface) or exactly twice (interior), and
    tet_surface_faces marks exactly the faces that appear once."""
    for level in range(tree.level_count):
        faces = np.sort(level_faces(tree, level).reshape(-1, 3), axis=1)
        _, inverse, counts = np.unique(faces, axis=0, return_inverse=True, return_counts=True)
        assert set(np.unique(counts)) <= {1, 2}, (level, np.unique(counts))
        start, count = tree.level_tet_start[level], tree.level_tet_count[level]
        flags = tree.tet_surface_faces[start:start + count].reshape(-1)
        np.testing.assert_array_equal(flags, counts[inverse.reshape(-1)] == 1)


def test_face_normals_point_outwards(tree):
    """TET_FACES winding: the normal (b - a) x (c - a) of face i of every (positively oriented)
    tet points away from its opposite vertex i, so surface faces render outward-facing."""
    x = tree.vertex_rest
    faces = tree.tet_vertices[:, TET_FACES]  # (T, 4, 3)
    normals = face_area_vectors(x, faces)
    towards_face = x[faces[..., 0]] - x[tree.tet_vertices]  # from vertex i to a point of face i
    assert np.all(np.einsum("tfi,tfi->tf", normals, towards_face) > 0)


def test_surface_faces_tile_the_level0_surface(tree):
    """At every level the surface faces' total area equals level 0's (rtol ROUNDOFF_REL), and
    for every parent the surface area of its 8 children equals its own (each of its surface
    faces is split into 4 child surface faces, no other child face is on the surface). The
    surface faces of every level form a closed surface: each of their edges is used by exactly
    two of them, once in each direction (consistent outward orientation)."""
    x = tree.vertex_rest
    area = np.linalg.norm(face_area_vectors(x, tree.tet_vertices[:, TET_FACES]), axis=2)
    surface_area = np.where(tree.tet_surface_faces, area, 0.0).sum(axis=1)  # (T,) per tet
    totals = [surface_area[s:s + c].sum() for s, c in zip(tree.level_tet_start, tree.level_tet_count)]
    np.testing.assert_allclose(totals, totals[0], rtol=ROUNDOFF_REL)
    for level in range(1, tree.level_count):
        start, count = tree.level_tet_start[level], tree.level_tet_count[level]
        per_parent = surface_area[start:start + count].reshape(-1, 8).sum(axis=1)
        parents = tree.tet_parent[start:start + count:8]
        np.testing.assert_allclose(per_parent, surface_area[parents], rtol=ROUNDOFF_REL, atol=ROUNDOFF_REL * totals[0])
    for level in range(tree.level_count):
        start, count = tree.level_tet_start[level], tree.level_tet_count[level]
        faces = level_faces(tree, level)[tree.tet_surface_faces[start:start + count]]  # (S, 3)
        directed = np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]])
        _, directed_counts = np.unique(directed, axis=0, return_counts=True)
        assert np.all(directed_counts == 1), level  # no edge twice in the same direction
        _, undirected_counts = np.unique(np.sort(directed, axis=1), axis=0, return_counts=True)
        assert np.all(undirected_counts == 2), level


def test_face_keys_agree_on_the_large_index_path(kuhn_box):
    """face_keys packs three indices into one int64 below 2^21 vertices and falls back to a
    row-wise unique above. Shifting all indices by 2^21 (forcing the fallback) must give the
    same partition of faces; both orders are lexicographic, so the inverses are identical."""
    tets = kuhn_box.level_tets(1).astype(np.int64)
    small = np.unique(face_keys(tets), return_inverse=True)[1]
    large = np.unique(face_keys(tets + 2 ** 21), return_inverse=True)[1]
    np.testing.assert_array_equal(small, large)


@pytest.mark.parametrize("name", ["kuhn_box", "five_box"])
def test_box_surface_faces_lie_on_the_boundary_planes(name, request):
    """For a box, every surface face of every level lies in one of the six boundary planes
    (all three corners share that coordinate, ROUNDOFF_ABS), its unit normal is that plane's
    outward axis (-e_k on the min plane, +e_k on the max plane, to ROUNDOFF_REL), and the
    total surface area is 2 (Lx Ly + Ly Lz + Lx Lz)."""
    tree = request.getfixturevalue(name)
    x = tree.vertex_rest
    low, high = x.min(axis=0), x.max(axis=0)
    surface = tree.tet_surface_faces
    faces = tree.tet_vertices[:, TET_FACES][surface]  # (S, 3)
    corners = x[faces]  # (S, 3, 3)
    normals = face_area_vectors(x, faces)
    unit = normals / np.linalg.norm(normals, axis=1, keepdims=True)
    on_low = np.all(np.abs(corners - low) < ROUNDOFF_ABS, axis=1)  # (S, 3) per axis
    on_high = np.all(np.abs(corners - high) < ROUNDOFF_ABS, axis=1)
    assert np.all(on_low.sum(axis=1) + on_high.sum(axis=1) == 1)  # exactly one plane per face
    expected = on_high.astype(float) - on_low.astype(float)
    np.testing.assert_allclose(unit, expected, atol=ROUNDOFF_REL)
    area = np.linalg.norm(normals, axis=1)
    levels = np.repeat(tree.tet_level[:, None], 4, axis=1)[surface]
    for level in range(tree.level_count):
        np.testing.assert_allclose(area[levels == level].sum(), box_surface_area(high - low), rtol=ROUNDOFF_REL)


# ---------------------------------------------------------------------------
# Vertices.

def test_new_vertices_are_midpoints_of_coarser_edges(tree):
    """Vertices of level l are rows [level_vertex_start[l], level_vertex_start[l+1]) and have
    vertex_level l; level-0 vertices have parent edge (-1, -1). Every vertex of level l >= 1
    is bit-for-bit the midpoint 0.5 (x_a + x_b) of its parent edge (a, b); a and b are of
    levels < l, and the parent edges of level l are exactly the distinct edges of the
    level-(l-1) tets, one new vertex each."""
    start = tree.level_vertex_start
    assert start[0] == 0 and start[-1] == tree.vertex_count and len(start) == tree.level_count + 1
    for level in range(tree.level_count):
        assert np.all(tree.vertex_level[start[level]:start[level + 1]] == level)
    assert np.all(tree.vertex_parent_edge[:start[1]] == -1)
    x = tree.vertex_rest
    for level in range(1, tree.level_count):
        new = np.arange(start[level], start[level + 1])
        a, b = tree.vertex_parent_edge[new].T
        assert np.all((a >= 0) & (b >= 0))
        assert np.all(tree.vertex_level[a] < level) and np.all(tree.vertex_level[b] < level)
        np.testing.assert_array_equal(x[new], 0.5 * (x[a] + x[b]))
        edges, _ = unique_edges(tree.level_tets(level - 1))
        parent_edges = np.sort(tree.vertex_parent_edge[new], axis=1)
        assert len(np.unique(parent_edges, axis=0)) == len(new) == len(edges)
        np.testing.assert_array_equal(np.unique(parent_edges, axis=0), np.unique(edges, axis=0))


def test_each_level_uses_exactly_its_vertices(tree):
    """The tets of level l use every vertex of levels 0..l and none of a finer level."""
    for level in range(tree.level_count):
        used = np.unique(tree.level_tets(level))
        np.testing.assert_array_equal(used, np.arange(tree.level_vertex_start[level + 1]))


def test_no_duplicate_vertices(tree):
    """All vertex_rest rows are distinct positions: the closest pair of vertices is at least
    a quarter of the finest edge length apart (deduplication of shared edges worked)."""
    from scipy.spatial import cKDTree

    x = tree.vertex_rest
    assert len(np.unique(x, axis=0)) == tree.vertex_count
    distance, _ = cKDTree(x).query(x, k=2)
    finest = tree.level_tets(tree.finest_level)
    shortest_edge = np.linalg.norm(x[finest[:, 1]] - x[finest[:, 0]], axis=1).min()
    assert distance[:, 1].min() > 0.25 * shortest_edge


# ---------------------------------------------------------------------------
# Patch test.

def test_affine_map_gives_the_same_F_everywhere(tree):
    """Map every vertex by x = A X + b (A seeded random with det > 0, b = (0.3, -0.2, 0.5) m).
    F = Ds Dm^-1 (Dm^-1 from tet_Dm_inv) equals A in every tet of every level to 1e-12:
    F is exact for an affine map, and the round-off in Ds (~|x| eps) times |Dm^-1| (~1/h with
    h >= 0.04 m) is ~1e-14."""
    rng = np.random.default_rng(1234)
    A = np.eye(3) + 0.3 * rng.standard_normal((3, 3))
    assert np.linalg.det(A) > 0.1
    b = np.array([0.3, -0.2, 0.5])
    x = tree.vertex_rest @ A.T + b
    corners = x[tree.tet_vertices]
    Ds = np.stack([corners[:, 1] - corners[:, 0], corners[:, 2] - corners[:, 0], corners[:, 3] - corners[:, 0]], axis=2)
    F = Ds @ tree.tet_Dm_inv
    assert np.abs(F - A).max() < 1e-12
    # And at rest F is the identity, i.e. tet_Dm_inv really is the inverse of the rest Dm.
    rest = tree.vertex_rest[tree.tet_vertices]
    Dm = np.stack([rest[:, 1] - rest[:, 0], rest[:, 2] - rest[:, 0], rest[:, 3] - rest[:, 0]], axis=2)
    assert np.abs(Dm @ tree.tet_Dm_inv - np.eye(3)).max() < 1e-12


# ---------------------------------------------------------------------------
# Voxelized surfaces and the embedded surface (docs/method.md).

def _voxel_volume(icosphere, pitch):
    vertices, tets, _ = voxelized_mesh(icosphere, pitch=pitch)
    return signed_volumes(vertices, tets).sum(), vertices, tets


def test_voxelized_sphere_volume(icosphere):
    """Voxels whose centre is inside the unit icosphere: volume vs the sphere's 4/3 pi.

    Measured: -7.37 % at radius/pitch = 5 and -1.19 % at radius/pitch = 10. Tolerances:
    - A hard bound: every kept voxel has its centre inside, so no level-0 vertex is farther
      than radius + sqrt(3)/2 pitch from the centre (asserted). That bound on the volume
      error (3 sqrt(3)/2 pitch/radius = 52 % at ratio 5) is far too loose to test with.
    - The voxel count is a lattice-point count in the ball (Gauss's problem); its error is
      a few percent at ratio 5, but here the grid is centred on the sphere, so the 30
      lattice points at exactly 5 pitches from the centre lie on the sphere and just outside
      the inscribed icosphere: 485 voxels are kept where the ball has volume 523.6, -7.4 %
      (with those 30: 515, -1.6 %). The icosphere itself is 0.86 % smaller than the sphere.
      So assert |error| < 8 % at ratio 5, < 3 % at ratio 10, and that the error shrinks.
    """
    sphere = 4.0 / 3.0 * np.pi
    errors = []
    for pitch in (0.2, 0.1):
        volume, vertices, tets = _voxel_volume(icosphere, pitch)
        assert np.linalg.norm(vertices, axis=1).max() <= 1.0 + np.sqrt(3) / 2 * pitch + ROUNDOFF_ABS
        errors.append(volume / sphere - 1.0)
    print(f"voxel volume error vs the sphere: {errors[0]:+.4f} (r/pitch 5), {errors[1]:+.4f} (r/pitch 10)")
    assert abs(errors[0]) < 0.08
    assert abs(errors[1]) < 0.03
    assert abs(errors[1]) < 0.5 * abs(errors[0])


def test_voxels_are_those_with_centre_inside(icosphere, ball):
    """Each level-0 voxel of the ball (6 Kuhn tets of one pitch-0.2 cube) has its centre inside
    the icosphere (winding number > 0.5, in fact ~1), i.e. the voxel grid and the cube corners
    are aligned, not shifted by half a pitch; the voxel count is 2910 / 6 = 485."""
    pitch = 0.2
    level0 = ball.level_tets(0)
    lower = ball.vertex_rest[level0].min(axis=1)  # (T, 3) the cube's corner (0, 0, 0)
    np.testing.assert_allclose(ball.vertex_rest[level0].max(axis=1) - lower, pitch, rtol=ROUNDOFF_REL)
    centres = np.unique(np.round((lower + 0.5 * pitch) / ROUNDOFF_ABS) * ROUNDOFF_ABS, axis=0)
    assert len(centres) * 6 == len(level0) == 2910
    w = winding_number(centres, icosphere.vertices, icosphere.faces)
    assert w.min() > 0.99


def test_embedded_surface_reproduces_rest_positions(ball, icosphere):
    """At every level, sum_k bary[l, v, k] * x[tet[l, v], k] == surface vertex v's rest
    position to 1e-10 m (|bary| <= ~5 for points up to sqrt(3)/2 pitch outside the voxel
    hull, so the round-off is ~1e-15). The tet of level l + 1 is a child of that of level l,
    and a point inside some level-0 tet (found by brute force over all tets) is inside its
    chosen tet at every level (min bary >= -1e-12)."""
    surface = ball.surface
    assert surface is not None
    np.testing.assert_array_equal(surface.vertices, icosphere.vertices)
    np.testing.assert_array_equal(surface.faces, icosphere.faces)
    x = ball.vertex_rest
    assert surface.tet.shape == (ball.level_count, len(surface.vertices))
    for level in range(ball.level_count):
        tets = surface.tet[level]
        assert np.all(ball.tet_level[tets] == level)
        recon = np.einsum("vk,vki->vi", surface.bary[level], x[ball.tet_vertices[tets]])
        assert np.abs(recon - surface.vertices).max() < 1e-10, level
        np.testing.assert_allclose(surface.bary[level].sum(axis=1), 1.0, atol=1e-12)
        if level > 0:
            np.testing.assert_array_equal(ball.tet_parent[tets], surface.tet[level - 1])
    # Brute force at level 0: bary = (1 - sum w, w) with w = Dm^-1 (p - x0) for all tets.
    level0 = np.arange(ball.level_tet_count[0])
    x0 = x[ball.tet_vertices[level0, 0]]
    w = np.einsum("tij,vtj->vti", ball.tet_Dm_inv[level0], surface.vertices[:, None, :] - x0[None])
    best_min = np.minimum(1.0 - w.sum(axis=2), w.min(axis=2)).max(axis=1)  # (V,)
    inside = best_min >= 0
    assert inside.sum() > 0.1 * len(inside)  # the test has points to check
    for level in range(ball.level_count):
        assert surface.bary[level][inside].min() >= -1e-12, level


def test_surface_samples_cover_each_triangle_within_the_spacing():
    """Every point of a triangle lies within 0.6 spacings of a sample or a vertex (5000 random
    points: 0.52 measured; samples twice as far apart give 0.96), and every sample lies on the
    triangle. A triangle shorter than the spacing gets none (its corners are vertices)."""
    vertices = np.array([[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [0.3, 0.8, 0.2]])
    faces = np.array([[0, 1, 2]])
    spacing = 0.1
    samples = surface_samples(vertices, faces, spacing)
    points = np.concatenate([vertices, samples])
    rng = np.random.default_rng(3)
    a, b = rng.random((2, 5000))
    flip = a + b > 1
    a[flip], b[flip] = 1 - a[flip], 1 - b[flip]
    probes = vertices[0] + a[:, None] * (vertices[1] - vertices[0]) + b[:, None] * (vertices[2] - vertices[0])
    nearest = np.linalg.norm(probes[:, None] - points[None], axis=2).min(axis=1)
    assert nearest.max() <= 0.6 * spacing, nearest.max()
    bary = barycentric(np.concatenate([samples, [[0.0, 0.0, 1.0]]])[:, None],   # a fourth corner off the plane
                       np.concatenate([vertices, [[0.0, 0.0, 1.0]]])[None])[:, 0]
    assert np.abs(bary[:-1, 3]).max() < 1e-12 and bary[:-1, :3].min() >= -1e-12
    assert len(surface_samples(vertices, faces, 1.5)) == 0   # shorter than the spacing: its corners do


def test_contact_samples_are_where_the_surface_is(ball, icosphere):
    """The contact samples: the surface vertices first, then levels in order, all on the unit
    icosphere's triangles (radii between its chord sag and 1). They reach over 4 times as many
    finest tets as the vertices alone (this mesh's triangles are larger than those tets). At
    rest q + d is the sample, q's clamped coordinates in [0, 1], d = 0 for a sample inside its tet."""
    surface = ball.surface
    n = len(surface.vertices)
    np.testing.assert_array_equal(surface.samples[:n], surface.vertices)
    assert set(np.unique(surface.sample_level)) <= set(range(ball.level_count))
    assert np.all(np.diff(surface.sample_level) >= 0)
    for level in range(ball.level_count):
        bary = surface.sample_bary[level]
        assert bary.min() >= 0 and np.abs(bary.sum(axis=1) - 1).max() < 1e-12
        q = np.einsum("pk,pkd->pd", bary, ball.vertex_rest[ball.tet_vertices[surface.sample_tet[level]]])
        assert np.abs(q + surface.sample_overhang[level] - surface.samples).max() < 1e-12
        raw = barycentric(surface.samples, ball.vertex_rest[ball.tet_vertices[surface.sample_tet[level]]])
        inside = raw.min(axis=1) >= 0
        assert np.abs(surface.sample_overhang[level][inside]).max() < 1e-12
    # on the sphere: the icosphere's flat triangles lie within its chord sag of radius 1
    radius = np.linalg.norm(surface.samples, axis=1)
    assert radius.max() <= 1.0 + 1e-12 and radius.min() > 0.98
    finest = ball.level_count - 1
    holding = np.unique(surface.sample_tet[finest, surface.sample_level <= finest])
    assert len(holding) > 4 * len(np.unique(surface.sample_tet[finest, :n]))


@pytest.mark.parametrize("quadratic", [False, True])
def test_the_embedded_surface_follows_affine_motions_exactly(icosphere, quadratic):
    """An affine map of the nodes (a general one: stretch, shear and turn) moves every embedded
    vertex by the same map to 1e-12, at every level, also the vertices outside their tets
    (q + F0 d is exact for affine motions)."""
    vertices, tets, surface = voxelized_mesh(icosphere, pitch=0.3)
    tree = build_hierarchy(vertices, tets, 2, surface_mesh=surface, quadratic=quadratic)
    A = np.array([[1.1, 0.2, 0.0], [-0.1, 0.9, 0.1], [0.05, 0.0, 1.2]])
    shift = np.array([0.3, -0.1, 2.0])
    outside = barycentric(tree.surface.vertices, tree.vertex_rest[tree.tet_vertices[tree.surface.tet[1]]]).min(axis=1) < 0
    assert outside.sum() > 10
    for level in range(2):
        moved, _ = embedded_positions(tree, tree.tet_level == level, tree.vertex_rest @ A.T + shift)
        np.testing.assert_allclose(moved, tree.surface.vertices @ A.T + shift, atol=1e-12)


def test_load_surface(icosphere, tmp_path):
    """An STL written by trimesh loads back watertight with the same volume (rtol 1e-6: STL
    stores float32 coordinates, ~6e-8 relative); a missing file gives MeshError 'does not
    exist', a file that holds no triangles 'could not be read' or 'no triangles'."""
    path = tmp_path / "ball.stl"
    icosphere.export(path)
    loaded = load_surface(str(path))
    assert loaded.is_watertight
    np.testing.assert_allclose(loaded.volume, icosphere.volume, rtol=1e-6)
    with pytest.raises(MeshError, match="does not exist"):
        load_surface(str(tmp_path / "missing.obj"))
    garbage = tmp_path / "garbage.obj"
    garbage.write_text("this is not a mesh\n")
    with pytest.raises(MeshError, match="could not be read|no triangles"):
        load_surface(str(garbage))


def test_voxelized_mesh_rejects_open_surface(icosphere):
    """An icosphere with one triangle removed is not watertight: MeshError 'not watertight'."""
    open_mesh = trimesh.Trimesh(icosphere.vertices, icosphere.faces[1:], process=False)
    with pytest.raises(MeshError, match="not watertight"):
        voxelized_mesh(open_mesh, pitch=0.2)


def test_voxelized_mesh_rejects_bad_pitch(icosphere):
    """pitch <= 0: MeshError 'pitch must be positive'; a pitch giving > 200 voxels across:
    MeshError 'larger pitch'."""
    with pytest.raises(MeshError, match="pitch must be positive"):
        voxelized_mesh(icosphere, pitch=0.0)
    with pytest.raises(MeshError, match="larger pitch"):
        voxelized_mesh(icosphere, pitch=0.005)


# ---------------------------------------------------------------------------
# Validation of user arrays.

def _two_tets():
    """Two positive tets sharing face (0, 1, 2)."""
    vertices = np.array([[0.0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1], [0.3, 0.3, -1]])
    return vertices, np.array([[0, 1, 2, 3], [0, 2, 1, 4]])


def test_validate_accepts_a_good_mesh():
    """The two-tet control mesh passes and comes back as float64 vertices, int32 tets."""
    vertices, tets = validate_tet_mesh(*_two_tets())
    assert vertices.dtype == np.float64 and tets.dtype == np.int32
    assert build_hierarchy(*_two_tets(), levels=2).level_tet_count.tolist() == [2, 16]


@pytest.mark.parametrize("case, message", [
    ("flat", "flat"),
    ("repeated_index", "repeats a vertex"),
    ("duplicate_position", "share one position"),
    ("index_too_large", "outside 0..4"),
    ("index_negative", "outside 0..4"),
    ("nan_vertex", "NaN"),
    ("float_indices", "integer"),
    ("three_tets_on_a_face", "shared by 3"),
    ("bad_shape", "shape"),
])
def test_validate_rejects_bad_meshes(case, message):
    """Each broken variant of the two-tet mesh raises MeshError whose message names the fault:
    a flat tet ('flat'), a repeated index ('repeats a vertex'), two vertices at one position
    ('share one position'), indices outside 0..N-1 ('outside 0..4'), a NaN coordinate ('NaN'),
    float indices ('integer'), a face shared by three tets ('shared by 3'), a wrong array shape
    ('shape'). build_hierarchy raises the same error."""
    vertices, tets = _two_tets()
    if case == "flat":
        vertices[3] = [0.5, 0.5, 0.0]  # in the plane of face (0, 1, 2)
    elif case == "repeated_index":
        tets[1] = [0, 2, 1, 1]
    elif case == "duplicate_position":
        vertices[4] = vertices[3]
    elif case == "index_too_large":
        tets[1, 3] = 5
    elif case == "index_negative":
        tets[1, 3] = -1
    elif case == "nan_vertex":
        vertices[2, 1] = np.nan
    elif case == "float_indices":
        tets = tets.astype(np.float64)
    elif case == "three_tets_on_a_face":
        vertices = np.vstack([vertices, [0.2, 0.2, 2.0]])
        tets = np.vstack([tets, [0, 1, 2, 5]])
    elif case == "bad_shape":
        tets = tets[:, :3]
    with pytest.raises(MeshError, match=message):
        validate_tet_mesh(vertices, tets, name="user mesh")
    with pytest.raises(MeshError, match="user mesh"):
        build_hierarchy(vertices, tets, 2, name="user mesh")


def test_build_rejects_zero_levels():
    """levels = 0: MeshError 'levels must be at least 1'."""
    with pytest.raises(MeshError, match="levels must be at least 1"):
        build_hierarchy(*_two_tets(), levels=0)


def test_user_tets_with_negative_orientation_are_accepted():
    """A user mesh with both tets negatively oriented is re-oriented: every tet of both levels
    has positive volume and every level's volumes sum to the input's |V| = 1/6 + 1/6 = 1/3 m^3."""
    vertices, tets = _two_tets()
    flipped = tets[:, [0, 2, 1, 3]]
    assert np.all(signed_volumes(vertices, flipped) < 0)
    tree = build_hierarchy(vertices, flipped, 3)
    assert np.all(tree.tet_rest_volume > 0)
    total = np.abs(signed_volumes(vertices, tets)).sum()
    np.testing.assert_allclose(total, 1.0 / 3.0, rtol=ROUNDOFF_REL)
    for start, count in zip(tree.level_tet_start, tree.level_tet_count):
        np.testing.assert_allclose(tree.tet_rest_volume[start:start + count].sum(), total, rtol=ROUNDOFF_REL)


# ---------------------------------------------------------------------------
# Build speed sanity (a print, never a timed assertion: docs/performance.md).

def test_build_100k_tet_kuhn_box():
    """A 4x4x2-cube Kuhn box (192 tets) refined to 4 levels has 192, 1536, 12288, 98304 tets
    (8x per level) and 27 + 125 + ... vertices: (2^l 4 + 1)(2^l 4 + 1)(2^l 2 + 1) at level l.
    The build time is printed only."""
    vertices, tets = box_mesh((4, 4, 2), (2.0, 2.0, 1.0))
    begin = time.perf_counter()
    tree = build_hierarchy(vertices, tets, 4)
    elapsed = time.perf_counter() - begin
    print(f"built 4-level Kuhn box, {tree.tet_count} tets ({tree.level_tet_count[-1]} finest) in {elapsed:.3f} s")
    assert tree.level_tet_count.tolist() == [192, 1536, 12288, 98304]
    expected_vertices = [(4 * 2 ** l + 1) ** 2 * (2 * 2 ** l + 1) for l in range(4)]
    assert np.diff(tree.level_vertex_start).cumsum().tolist() == expected_vertices
