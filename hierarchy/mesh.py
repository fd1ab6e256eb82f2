"""Level-0 tetrahedral meshes: boxes of cubes, user arrays, voxelized surfaces."""
import itertools

import numpy as np

from hierarchy.progress import progress
from hierarchy.quality import signed_volumes


class MeshError(ValueError):
    """A level-0 mesh that cannot be used; the message names what is wrong."""


# Kuhn (Freudenthal) split: the 6 monotone paths (0,0,0) -> (1,1,1) of a unit
# cube, one per permutation of the axes. Vertex order follows the path, which
# is what makes Bey's refinement give 8 congruent Kuhn children.
def _kuhn_cube_tets():
    tets = []
    for axes in itertools.permutations(range(3)):
        corner = np.zeros(3, dtype=int)
        path = [corner.copy()]
        for a in axes:
            corner[a] += 1
            path.append(corner.copy())
        tets.append(path)
    return np.array(tets)  # (6, 4, 3) corner offsets


# The paper's 5-per-cube split: a regular centre tetrahedron on the corners of
# one parity and four corner tetrahedra; alternate cubes use the mirrored
# parity so faces match between neighbours.
def _five_cube_tets(mirrored):
    corners = {(0, 0, 0): [(1, 0, 0), (0, 1, 0), (0, 0, 1)],
               (1, 1, 0): [(0, 1, 0), (1, 0, 0), (1, 1, 1)],
               (1, 0, 1): [(1, 0, 0), (0, 0, 1), (1, 1, 1)],
               (0, 1, 1): [(0, 0, 1), (0, 1, 0), (1, 1, 1)]}
    tets = [[apex] + others for apex, others in corners.items()]
    tets.append([(1, 0, 0), (0, 1, 0), (0, 0, 1), (1, 1, 1)])
    tets = np.array(tets)
    if mirrored:  # reflect x -> 1 - x: the other parity
        tets[:, :, 0] = 1 - tets[:, :, 0]
    return tets


def box_mesh(cells, size, cube_split="kuhn", origin=(0.0, 0.0, 0.0)):
    """A box of nx x ny x nz cubes split into tetrahedra.

    cells: (nx, ny, nz) cube counts; size: (Lx, Ly, Lz) in metres;
    cube_split: "kuhn" (6 per cube, default) or "five" (the paper's base).
    Returns vertices (N, 3) float64 and tets (T, 4) int32, positively oriented.
    """
    nx, ny, nz = (int(c) for c in cells)
    if min(nx, ny, nz) < 1:
        raise MeshError(f"cells must be positive integers, got {tuple(cells)}")
    cubes = np.stack(np.meshgrid(np.arange(nx), np.arange(ny), np.arange(nz),
                                 indexing="ij"), axis=-1).reshape(-1, 3)
    h = np.asarray(size, dtype=np.float64) / np.array([nx, ny, nz])
    return cubes_mesh(cubes, h, origin, cube_split)


def cubes_mesh(cubes, h, origin=(0.0, 0.0, 0.0), cube_split="kuhn"):
    """Tetrahedra of a set of grid cubes, with corners shared between cubes.

    cubes: (K, 3) integer cube indices (any subset of a grid);
    h: cube edge length (scalar or per axis), metres; origin: position of corner (0, 0, 0).
    """
    if cube_split not in ("kuhn", "five"):
        raise MeshError(f"cube_split must be 'kuhn' or 'five', got {cube_split!r}")
    cubes = np.asarray(cubes, dtype=np.int64)
    if cube_split == "kuhn":
        offsets = np.broadcast_to(_kuhn_cube_tets(), (len(cubes), 6, 4, 3))
    else:
        mirrored = (cubes.sum(axis=1) % 2 == 1)[:, None, None, None]
        offsets = np.where(mirrored, _five_cube_tets(True)[None], _five_cube_tets(False)[None])
    corners = (cubes[:, None, None, :] + offsets).reshape(-1, 3)
    unique_corners, tets = np.unique(corners, axis=0, return_inverse=True)
    vertices = np.asarray(origin, dtype=np.float64) + unique_corners * np.asarray(h, dtype=np.float64)
    return vertices, orient_positive(vertices, tets.reshape(-1, 4).astype(np.int32))


def orient_positive(vertices, tets):
    """Make every tetrahedron positively oriented: swap vertices 1 and 3 where negative.

    Of the orderings that flip the sign, (v0, v3, v2, v1) is the one that keeps
    a Kuhn tetrahedron's refinement a single similarity class (checked in tests).
    """
    tets = np.array(tets, copy=True)
    negative = signed_volumes(vertices, tets) < 0
    tets[negative] = tets[negative][:, [0, 3, 2, 1]]
    return tets


def load_surface(path, log=print):
    """A triangle mesh from a file trimesh reads (OBJ, STL, PLY, GLB, ...), its winding made
    consistent and its normals outward (exported meshes often have them inverted, which would
    make every voxel test 'outside'); the repair is logged."""
    import os

    import trimesh

    if not os.path.isfile(path):
        raise MeshError(f"mesh file {path!r} does not exist")
    try:
        mesh = trimesh.load(path, force="mesh")
    except Exception as error:  # trimesh raises many kinds; the user needs one line
        raise MeshError(f"mesh file {path!r} could not be read: {error}") from None
    if len(mesh.faces) == 0:
        raise MeshError(f"mesh file {path!r} holds no triangles")
    if mesh.is_watertight and not (mesh.is_winding_consistent and mesh.volume > 0):
        trimesh.repair.fix_normals(mesh)   # consistent winding, then outward (positive volume)
        log(f"note: {os.path.basename(path)}: triangle winding repaired (normals were inconsistent or inward)")
    return mesh


# Files meshio reads as volume meshes; their tetrahedra become level 0 directly.
TET_MESH_SUFFIXES = (".msh", ".vtu", ".vtk", ".mesh")


def is_tet_mesh_file(path):
    import os

    return os.path.splitext(str(path))[1].lower() in TET_MESH_SUFFIXES


def load_tet_mesh(path):
    """(vertices (N, 3), tets (T, 4)) of the tetrahedra in a volume mesh file meshio reads
    (Gmsh .msh, VTK .vtu/.vtk, Medit .mesh). 10-node tetrahedra give their corners (the
    hierarchy makes its own edge nodes); other cells (surface triangles, lines, points that
    Gmsh files carry) and the vertices only they use are dropped."""
    import os

    import meshio

    if not os.path.isfile(path):
        raise MeshError(f"mesh file {path!r} does not exist")
    try:
        mesh = meshio.read(path)
    except Exception as error:  # meshio raises many kinds; the user needs one line
        raise MeshError(f"mesh file {path!r} could not be read: {' '.join(str(error).split())}") from None
    blocks = [np.asarray(cells.data)[:, :4] for cells in mesh.cells if cells.type in ("tetra", "tetra10")]
    if not blocks:
        kinds = ", ".join(sorted({cells.type for cells in mesh.cells})) or "no cells"
        raise MeshError(f"mesh file {path!r} holds no tetrahedra ({kinds}); surface meshes go through "
                        f"an OBJ/STL/PLY file, which is voxelized")
    tets = np.concatenate(blocks)
    used, compact = np.unique(tets, return_inverse=True)
    return np.asarray(mesh.points, dtype=np.float64)[used, :3], compact.reshape(tets.shape).astype(np.int64)


def voxelized_mesh(surface, pitch, cube_split="kuhn", name="mesh"):
    """Fill a watertight trimesh with voxels of edge ``pitch`` (metres), 6 Kuhn tets each.

    Returns vertices, tets and the original surface (vertices, faces) for embedding.
    """
    if not surface.is_watertight:
        raise MeshError(f"{name}: surface mesh is not watertight (voxel filling needs a closed surface)")
    if not pitch > 0:
        raise MeshError(f"{name}: voxel pitch must be positive, got {pitch}")
    extent = float(np.max(surface.extents))
    if extent / pitch > 200:
        raise MeshError(f"{name}: pitch {pitch} m gives {extent / pitch:.0f} voxels across a body "
                        f"{extent:.3g} m wide; " + _size_hint(extent, "use a larger pitch (MeshFile.pitch, --pitch)"))
    if pitch > extent:
        raise MeshError(f"{name}: pitch {pitch} m is larger than the body, {extent:.3g} m wide; "
                        + _size_hint(extent, "use a smaller pitch (MeshFile.pitch, --pitch)"))
    grid = surface.voxelized(pitch).fill()
    filled = np.asarray(grid.sparse_indices)
    # trimesh keeps every voxel the surface touches, which overestimates the
    # volume by about half a voxel layer; keep the voxels whose centre is inside.
    inside = winding_number(grid.indices_to_points(filled), surface.vertices, surface.faces) > 0.5
    filled = filled[inside]
    if len(filled) == 0:
        raise MeshError(f"{name}: no voxel centre of pitch {pitch} m lies inside a body {extent:.3g} m wide; "
                        + _size_hint(extent, "use a smaller pitch (MeshFile.pitch, --pitch)"))
    # Voxel (i, j, k) is centred on indices_to_points; its corner (0, 0, 0) is half a pitch below.
    origin = grid.indices_to_points(np.zeros((1, 3)))[0] - 0.5 * pitch
    vertices, tets = cubes_mesh(filled, pitch, origin, cube_split)
    return vertices, tets, (np.asarray(surface.vertices, dtype=np.float64), np.asarray(surface.faces))


# Bodies outside these sizes are most likely a file in other units (millimetres, or kilometres).
LIKELY_METRES = (1e-3, 10.0)


def _size_hint(extent, otherwise):
    """What to change about a voxelized body of ``extent`` metres: its units when they look wrong."""
    if extent > LIKELY_METRES[1]:
        return (f"a body this large is most likely in millimetres or centimetres: scale it "
                f"(MeshFile.scale, --mesh-scale 0.001 for millimetres)")
    if extent < LIKELY_METRES[0]:
        return f"a body this small is most likely in other units: scale it (MeshFile.scale, --mesh-scale 1000)"
    return otherwise


def winding_number(points, vertices, faces):
    """Generalised winding number (P,) of points w.r.t. a closed triangle mesh: 1 inside, 0 outside.

    Sum of signed solid angles of the triangles (Van Oosterom and Strackee), chunked over points.
    """
    points = np.asarray(points, dtype=np.float64)
    tri = np.asarray(vertices, dtype=np.float64)[np.asarray(faces)]  # (F, 3, 3)
    out = np.empty(len(points))
    chunk = max(1, 4_000_000 // len(tri))  # bounds the (chunk, F, 3, 3) temporaries to ~300 MB
    for s in progress(range(0, len(points), chunk), "voxelizing: inside test"):
        r = tri[None, :, :, :] - points[s:s + chunk, None, None, :]  # (p, F, 3, 3)
        length = np.linalg.norm(r, axis=3)
        a, b, c = r[:, :, 0], r[:, :, 1], r[:, :, 2]
        la, lb, lc = length[:, :, 0], length[:, :, 1], length[:, :, 2]
        numerator = np.einsum("pfi,pfi->pf", a, np.cross(b, c))
        denominator = (la * lb * lc + np.einsum("pfi,pfi->pf", a, b) * lc
                       + np.einsum("pfi,pfi->pf", b, c) * la + np.einsum("pfi,pfi->pf", c, a) * lb)
        out[s:s + chunk] = np.arctan2(numerator, denominator).sum(axis=1) / (2.0 * np.pi)
    return out
