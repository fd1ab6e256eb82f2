"""What leaves a run: per-frame stats rows, surface frames for viewers, exported meshes.

A headless run owns these files in its output folder (``clear_run_files`` removes a previous
run's before it starts, so two simulations never mix): frame_*.png and the video (FrameWriter),
stats.csv, mesh/surface_*.ply (``--export ply``), volume/volume_*.vtu and <folder>.pvd
(``--export vtu``). Every file is written under a temporary name and renamed into place, so
an interrupted run leaves complete files only.
"""
import csv
import os
import xml.etree.ElementTree as ElementTree
from pathlib import Path

import numpy as np

from hierarchy.shape import barycentric_gradients, quadratic_shape_gradients, quadrature
from precompute.fem import determinant
from precompute.voigt import tensor_from_voigt, voigt_from_tensor
from sim.render import SurfaceFrame, color_by_level, color_by_material, color_by_scalar
from sim.render.geometry import COLLIDER_COLOR, collider_surfaces
from sim.render.legend import level_legend, material_legend, strain_legend
from sim.render.writer import TEMP_PREFIX, interrupts_deferred

EXPORT_KINDS = ("vtu", "ply")
STATS_FILE = "stats.csv"
SURFACE_FOLDER, VOLUME_FOLDER = "mesh", "volume"
# VTK's 10-node tetrahedron numbers its edge nodes 01, 12, 02, 03, 13, 23 (after the corners);
# the hierarchy's are 01, 02, 03, 12, 13, 23 (hierarchy.refine.TET_EDGES).
VTK_QUADRATIC_TET_ORDER = np.array([0, 1, 2, 3, 4, 7, 5, 6, 8, 9])


def surface_frame(run, color_by, edges=None, legend=None):
    """The run's visible surface as a SurfaceFrame coloured by level, strain or material.

    edges: draw the element edges (then the tets' own surface is shown, also for a body whose
    embedded surface is drawn otherwise); legend: say what the colours mean. None: the scene's
    Render.edges and Render.legend. The scene's sphere and box colliders are drawn too, unless
    its Render.colliders is False.
    """
    render = run.scene.render
    edges = render.edges if edges is None else edges
    legend = render.legend if legend is None else legend
    positions, triangles, tet = run.surface(embedded=not edges)
    key = None
    if color_by == "level":
        colors = color_by_level(run.tree.tet_level[tet], run.tree.level_count)
        key = level_legend(run.tree.level_count)
    elif color_by == "strain":
        strain = run.tet_strain_magnitude()[tet]
        vmax = float(strain.max()) if len(strain) and strain.max() > 0 else 1.0
        colors = color_by_scalar(strain, vmax=vmax)
        key = strain_legend(vmax)
    else:
        colors = color_by_material(run.tet_material[tet])
        names = [material.name for material in run.scene.materials]
        key = material_legend(names, color_by_material(np.arange(len(names))))
    if render.colliders:   # drawn as part of the frame's surface, in their own colour
        shapes, shape_triangles = collider_surfaces(run.scene.colliders, run.time)
        triangles = np.concatenate([triangles, shape_triangles + len(positions)])
        positions = np.concatenate([positions, shapes])
        colors = np.concatenate([colors, np.broadcast_to(COLLIDER_COLOR, shapes.shape)])
    return SurfaceFrame(np.asarray(positions, np.float32), np.asarray(triangles, np.int32),
                        np.asarray(colors, np.float32), legend=key if legend else None,
                        edges=run.surface_edges() if edges else None)


class StatsWriter:
    """stats.csv, one complete row per frame, flushed so an interrupted run keeps every row."""

    def __init__(self, path):
        os.makedirs(os.path.dirname(path) or ".", exist_ok=True)
        self.handle = open(path, "w", newline="")
        self.writer = None

    def write(self, row):
        if self.writer is None:
            self.writer = csv.DictWriter(self.handle, fieldnames=list(row))
            self.writer.writeheader()
        self.writer.writerow(row)
        self.handle.flush()

    def close(self):
        self.handle.close()


def clear_run_files(out_dir):
    """Remove what a previous run wrote into ``out_dir`` besides frames and video (FrameWriter
    clears those): stats.csv, surface PLYs, volume VTUs, the PVD collection, temp files."""
    out_dir = Path(out_dir)
    if not out_dir.is_dir():
        return
    owned = [out_dir / STATS_FILE, out_dir / f"{out_dir.resolve().name}.pvd", *out_dir.glob(f"{TEMP_PREFIX}*.pvd")]
    for folder, pattern in ((SURFACE_FOLDER, "surface_*.ply"), (VOLUME_FOLDER, "volume_*.vtu")):
        owned += [*(out_dir / folder).glob(pattern), *(out_dir / folder).glob(f"{TEMP_PREFIX}*")]
    for path in owned:
        if path.is_file():
            path.unlink()


def parse_export_kinds(text):
    """'vtu', 'ply' or 'vtu,ply' -> a tuple of kinds; ValueError naming the bad one."""
    kinds = tuple(k.strip().lower() for k in text.split(",") if k.strip())
    unknown = [k for k in kinds if k not in EXPORT_KINDS]
    if unknown or not kinds:
        raise ValueError(f"expected {', '.join(EXPORT_KINDS)} or both separated by a comma, got {text!r}")
    return kinds


def _write_atomically(path, write):
    """``write(temp_path)`` then rename onto ``path``; an interrupt never leaves a partial file."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    temp = path.with_name(TEMP_PREFIX + path.name)
    with interrupts_deferred():
        try:
            write(temp)
            os.replace(temp, path)
        except BaseException:
            temp.unlink(missing_ok=True)
            raise


def export_surface_ply(run, path):
    """Deformed surface as PLY (for Blender and similar), written atomically."""
    import trimesh

    positions, triangles, _ = run.surface()
    mesh = trimesh.Trimesh(positions, triangles, process=True)  # merge per-face duplicates
    _write_atomically(path, lambda temp: Path(temp).write_bytes(mesh.export(file_type="ply")))


class SurfaceSeries:
    """``--export ply``: mesh/surface_<frame>.ply, frame 0 (the rest shape) included."""

    def __init__(self, out_dir):
        self.folder = Path(out_dir) / SURFACE_FOLDER

    def write(self, run):
        export_surface_ply(run, self.folder / f"surface_{run.frame:05d}.ply")


def von_mises(sigma):
    """(...,) von Mises equivalent of symmetric stresses (..., 3, 3), Pa."""
    deviator = sigma - np.trace(sigma, axis1=-2, axis2=-1)[..., None, None] * np.eye(3) / 3.0
    return np.sqrt(1.5 * np.einsum("...ij,...ij->...", deviator, deviator))


def _shape_gradients(run, tets, quadrature_points):
    """Node indices (A, n) of the tets ``tets`` and their shape gradients (A, Q, n, 3) with the
    weights (A, Q), m^3: at the element's own quadrature points, or at its centre alone (weight V)."""
    tree = run.tree
    nodes = tree.tet_nodes[tets] if tree.quadratic else tree.tet_vertices[tets]
    if quadrature_points:
        G, weights = quadrature(tree.vertex_rest[tree.tet_vertices[tets]], tree.quadratic)
        return nodes, G, weights
    Dm_inv = tree.tet_Dm_inv[tets]
    G = quadratic_shape_gradients(Dm_inv, np.full(4, 0.25)) if tree.quadratic else barycentric_gradients(Dm_inv)
    return nodes, G[:, None], tree.tet_rest_volume[tets][:, None]


def _deformation(run, x, tets, quadrature_points):
    """F (A, Q, 3, 3), Green strain E (A, Q, 3, 3) and the weights (A, Q) of the tets ``tets``."""
    nodes, G, weights = _shape_gradients(run, tets, quadrature_points)
    F = np.einsum("ani,aqnj->aqij", x[nodes].astype(np.float64), G)
    return F, 0.5 * (np.swapaxes(F, -1, -2) @ F - np.eye(3)), weights


def centre_strain_and_stress(run, x, tets):
    """Green strain E (A, 3, 3) and Cauchy stress (A, 3, 3), Pa, at the centre of the tets
    ``tets`` (indices into the tree) for positions x (N, 3): F from the element's own shape
    functions (linear, or quadratic at barycentric 1/4), elastic StVK stress S = C e(E), the
    tet's own (for coarse tets, precomputed) C, sigma = F S F^T / det F."""
    F, E, _ = _deformation(run, x, tets, quadrature_points=False)
    F, E = F[:, 0], E[:, 0]
    S = tensor_from_voigt(np.einsum("aij,aj->ai", run.precompute.tet_C[tets], voigt_from_tensor(E, engineering=True)))
    J = determinant(F)
    sigma = F @ S @ np.swapaxes(F, -1, -2) / np.where(np.abs(J) > 1e-12, J, 1e-12)[:, None, None]
    return E, sigma


def strain_energy(run, x, tets):
    """StVK strain energy (J) of the tets ``tets`` at positions x (N, 3): 1/2 e(E) . C e(E)
    integrated by the element's own rule (one point for linear tets, the 4-point rule for
    quadratic ones), with each tet's own (for coarse tets, precomputed) C."""
    if len(tets) == 0:
        return 0.0
    _, E, weights = _deformation(run, x, tets, quadrature_points=True)
    e = voigt_from_tensor(E, engineering=True)
    density = 0.5 * np.einsum("aqi,aij,aqj->aq", e, run.precompute.tet_C[tets], e)
    return float(np.sum(density * weights))


def energy_and_momentum(run, vertex_mass):
    """Kinetic, StVK elastic and gravitational energy (J; gravity's relative to the origin),
    linear (kg m/s) and angular momentum (about the origin, kg m^2/s) of the degrees of
    freedom (used, not hanging vertices, which carry the lumped masses ``vertex_mass`` (N,))."""
    snap = run.snapshot()
    dof = snap.vertex_used & ~snap.vertex_hanging
    m, x, v = vertex_mass[dof].astype(np.float64), snap.x[dof].astype(np.float64), snap.v[dof].astype(np.float64)
    gravity = np.asarray(run.scene.simulation.gravity, dtype=np.float64)
    return dict(kinetic=0.5 * float(np.sum(m * np.sum(v * v, axis=1))),
                elastic=strain_energy(run, snap.x, np.flatnonzero(snap.tet_active)),
                gravitational=-float(np.sum(m * (x @ gravity))),
                momentum=(m[:, None] * v).sum(axis=0), angular_momentum=(m[:, None] * np.cross(x, v)).sum(axis=0))


def volume_mesh(run):
    """The active volume mesh as a meshio.Mesh: tetra (linear) or tetra10 (quadratic, VTK's node
    order), point data displacement and velocity (m, m/s), cell data level, material, Green
    strain (xx, yy, zz, xy, yz, xz: VTK's symmetric-tensor order, tensor shears) and von Mises
    stress (Pa) at each element's centre."""
    import meshio

    tree, snap = run.tree, run.snapshot()
    active = np.flatnonzero(snap.tet_active)
    nodes = tree.tet_nodes[active][:, VTK_QUADRATIC_TET_ORDER] if tree.quadratic else tree.tet_vertices[active]
    used, local = np.unique(nodes, return_inverse=True)
    E, sigma = centre_strain_and_stress(run, snap.x, active)
    strain = E[:, [0, 1, 2, 0, 1, 0], [0, 1, 2, 1, 2, 2]]   # VTK's order, tensor shears
    cell_type = "tetra10" if tree.quadratic else "tetra"
    return meshio.Mesh(
        snap.x[used].astype(np.float64), [(cell_type, local.reshape(nodes.shape).astype(np.int64))],
        point_data={"displacement": (snap.x[used] - tree.vertex_rest[used]).astype(np.float64),
                    "velocity": snap.v[used].astype(np.float64)},
        cell_data={"level": [tree.tet_level[active].astype(np.int32)],
                   "material": [run.tet_material[active].astype(np.int32)],
                   "green_strain": [strain], "von_mises_stress": [von_mises(sigma)]})


class VolumeSeries:
    """``--export vtu``: volume/volume_<frame>.vtu per frame (frame 0 included) and the ParaView
    collection <folder>.pvd listing them with their simulated times, rewritten after each frame
    so that it always lists complete files only."""

    def __init__(self, out_dir):
        self.out_dir = Path(out_dir)
        self.pvd_path = self.out_dir / f"{self.out_dir.resolve().name}.pvd"
        self.entries = []   # (time s, path relative to the PVD)

    def write(self, run):
        relative = f"{VOLUME_FOLDER}/volume_{run.frame:05d}.vtu"
        mesh = volume_mesh(run)
        _write_atomically(self.out_dir / relative, lambda temp: mesh.write(temp, file_format="vtu"))
        self.entries.append((run.time, relative))
        _write_atomically(self.pvd_path, self._write_pvd)

    def _write_pvd(self, path):
        root = ElementTree.Element("VTKFile", type="Collection", version="0.1")
        collection = ElementTree.SubElement(root, "Collection")
        for time, relative in self.entries:
            ElementTree.SubElement(collection, "DataSet", timestep=repr(float(time)), part="0", file=relative)
        ElementTree.ElementTree(root).write(path, xml_declaration=True, encoding="utf-8")


def read_pvd(path):
    """[(time s, absolute path)] of a PVD collection (tests and tools)."""
    folder = Path(path).parent
    return [(float(d.get("timestep")), folder / d.get("file")) for d in ElementTree.parse(path).iter("DataSet")]


def exporters(kinds, out_dir):
    """The per-frame writers of ``kinds`` (from parse_export_kinds)."""
    return [{"vtu": VolumeSeries, "ply": SurfaceSeries}[kind](out_dir) for kind in kinds]
