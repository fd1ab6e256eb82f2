"""``main.py --export vtu,ply``: per-frame meshes read back by meshio and trimesh as the run's.

main.main runs in-process with ``sim.runner.Run`` wrapped so the test can reach the run
main.py drove: after the last frame, ``run.surface()`` is what the last PLY must hold once
its per-face duplicate corners are merged, and the last VTU holds the active tets. Two scenes
cover both surface kinds: the cantilever (the closed surface of the active tets, refined near
the wall by frame 2) and the rubber ball (a sphere embedded in its voxels). A tetrahedral mesh
written by meshio in Gmsh's format runs, and the exported strain and stress are checked
against affine deformations.
"""
import csv
import dataclasses
import os
import types

import meshio
import numpy as np
import pytest
import trimesh

import main
import sim.runner
from hierarchy.mesh import box_mesh
from hierarchy.tree import build_hierarchy
from sim.backend import init_taichi
from sim.materials import isotropic
from sim.output import VTK_QUADRATIC_TET_ORDER, centre_strain_and_stress, read_pvd, volume_mesh, von_mises
from sim.scene import Levels, MeshFile, Scene, SceneError, Simulation, TetMesh

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
FRAMES = 2


@pytest.fixture
def recorded_runs(monkeypatch):
    """The Run objects main.main creates, in order."""
    runs = []

    class RecordedRun(sim.runner.Run):
        def __init__(self, *args, **kwargs):
            super().__init__(*args, **kwargs)
            runs.append(self)

    monkeypatch.setattr(sim.runner, "Run", RecordedRun)
    return runs


@pytest.mark.parametrize("scene, euler_number", [("cantilever", 2), ("rubber_ball", 2)])
def test_exported_mesh_loads_back(tmp_path, monkeypatch, capsys, recorded_runs, scene, euler_number):
    monkeypatch.chdir(ROOT)  # as a user runs main.py
    out = tmp_path / scene
    (out / "mesh").mkdir(parents=True)
    (out / "mesh" / "surface_00099.ply").write_text("a previous, longer run's frame")
    (out / "notes.txt").write_text("the user's own file")
    status = main.main([os.path.join(ROOT, "scenes", f"{scene}.py"), "--headless", "--renderer", "null",
                        "--no-video", "--frames", str(FRAMES), "--export", "vtu,ply", "--out", str(out)])
    assert status == 0, capsys.readouterr().err
    (run,) = recorded_runs
    assert (out / "notes.txt").exists(), "a file the run does not own was removed"
    mesh_dir = out / "mesh"
    names = sorted(os.listdir(mesh_dir))
    # frame 0 (the rest shape) included; no temp files and no previous run's frames left
    assert names == [f"surface_{frame:05d}.ply" for frame in range(FRAMES + 1)], names
    check_volume_series(out, run)

    loaded = trimesh.load(mesh_dir / names[-1], process=False)
    positions, triangles, _ = run.surface()
    merged = trimesh.Trimesh(positions, triangles, process=True)
    distinct = len(np.unique(np.asarray(positions, np.float64), axis=0))
    assert len(loaded.vertices) == len(merged.vertices) == distinct, (
        f"PLY has {len(loaded.vertices)} vertices, the merged surface {len(merged.vertices)}, "
        f"{distinct} distinct positions")
    assert len(loaded.faces) == len(triangles)
    # f32 positions written as PLY floats: equal to the run's up to f32 rounding
    assert np.allclose(np.sort(loaded.vertices, axis=0), np.sort(merged.vertices, axis=0), atol=1e-6)
    assert loaded.is_watertight and loaded.euler_number == euler_number, (
        f"watertight {loaded.is_watertight}, Euler number {loaded.euler_number}")
    first = trimesh.load(mesh_dir / names[0], process=False)
    assert first.vertices[:, 1].min() > loaded.vertices[:, 1].min(), "the exported frames do not follow the fall"


def check_volume_series(out, run):
    """The PVD lists frames 0..FRAMES at stats.csv's times; the last VTU is the run's active
    mesh; the probes' displacements in the VTUs are stats.csv's; frame 0 is unstrained."""
    series = read_pvd(out / f"{out.name}.pvd")
    assert sorted(os.listdir(out / "volume")) == [f"volume_{frame:05d}.vtu" for frame in range(FRAMES + 1)]
    with open(out / "stats.csv") as handle:
        rows = list(csv.DictReader(handle))
    assert [time for time, _ in series] == pytest.approx([0.0] + [float(row["time"]) for row in rows], abs=1e-6)
    meshes = [meshio.read(path) for _, path in series]
    tree, snap = run.tree, run.snapshot()
    active = np.flatnonzero(snap.tet_active)
    (cells,) = meshes[-1].cells
    assert cells.type == ("tetra10" if tree.quadratic else "tetra") and len(cells.data) == len(active)
    assert np.array_equal(np.sort(meshes[-1].cell_data["level"][0]), np.sort(tree.tet_level[active]))
    assert np.allclose(meshes[-1].points, snap.x[np.unique(tree.tet_nodes[active] if tree.quadratic
                                                           else tree.tet_vertices[active])], atol=1e-6)
    for mesh, row in zip(meshes[1:], rows):
        rest = mesh.points - mesh.point_data["displacement"]
        for name, ids in run.probe_vertices.items():
            # a probe's level-0 vertices are corners of the active tets at every level
            at = [np.flatnonzero(np.all(np.abs(rest - p) < 1e-5, axis=1))[0] for p in tree.vertex_rest[ids]]
            mean = mesh.point_data["displacement"][at].mean(axis=0)
            expected = [float(row[f"{name}_d{axis}"]) for axis in "xyz"]
            assert mean == pytest.approx(expected, rel=1e-4, abs=1e-9), (name, row["frame"])
    # the rest shape in f32: strains of rounding (about 1e-7), stresses of rounding times C
    rest_strain = meshes[0].cell_data["green_strain"][0]
    assert np.abs(rest_strain).max() < 1e-5
    assert meshes[0].cell_data["von_mises_stress"][0].max() < 1e-5 * run.precompute.tet_C.max()


@pytest.fixture(scope="module")
def quadratic_block():
    """A two-level quadratic tree of a unit-ish box and a stand-in for the run volume_mesh reads."""
    vertices, tets = box_mesh((2, 1, 1), (0.4, 0.2, 0.2))
    tree = build_hierarchy(vertices, tets, 2, quadratic=True)
    material = isotropic(E=1.0e6, nu=0.3, density=1000.0)
    constants = types.SimpleNamespace(tet_C=np.broadcast_to(material.C, (tree.tet_count, 6, 6)))
    return types.SimpleNamespace(tree=tree, precompute=constants), material


def test_vtu_nodes_are_in_vtk_order(quadratic_block):
    """VTK's 10-node tet: corners, then the midpoints of edges 01, 12, 02, 03, 13, 23."""
    run, _ = quadratic_block
    nodes = run.tree.tet_nodes[:, VTK_QUADRATIC_TET_ORDER]
    x = run.tree.vertex_rest[nodes]
    for k, (i, j) in enumerate([(0, 1), (1, 2), (0, 2), (0, 3), (1, 3), (2, 3)]):
        assert np.allclose(x[:, 4 + k], 0.5 * (x[:, i] + x[:, j]), atol=1e-12), (k, i, j)


@pytest.mark.parametrize("quadratic", [True, False])
def test_exported_strain_and_stress_of_affine_maps(quadratic_block, quadratic):
    """x = A X gives E = (A^T A - I) / 2 in every tet at every level, whichever element order;
    a rigid rotation gives no strain and no stress; a uniaxial stretch of nu = 0.3 StVK gives
    the von Mises stress of its Cauchy stress, here written out from Lame's constants."""
    block, material = quadratic_block
    run = block if quadratic else types.SimpleNamespace(
        tree=dataclasses.replace(block.tree, tet_nodes=None), precompute=block.precompute)
    tets = np.arange(run.tree.tet_count)
    angle = 0.7
    rotation = np.array([[np.cos(angle), -np.sin(angle), 0], [np.sin(angle), np.cos(angle), 0], [0, 0, 1]])
    E, sigma = centre_strain_and_stress(run, run.tree.vertex_rest @ rotation.T, tets)
    assert np.abs(E).max() < 1e-12 and np.abs(sigma).max() < 1e-12 * 1e6
    stretch = 0.01
    A = np.diag([1 + stretch, 1.0, 1.0])
    E, sigma = centre_strain_and_stress(run, run.tree.vertex_rest @ A.T, tets)
    exx = stretch + 0.5 * stretch ** 2
    assert np.allclose(E, np.diag([exx, 0.0, 0.0]), atol=1e-12)
    E_mod, nu = 1.0e6, 0.3
    lam, mu = E_mod * nu / ((1 + nu) * (1 - 2 * nu)), E_mod / (2 * (1 + nu))
    S = np.diag([lam * exx + 2 * mu * exx, lam * exx, lam * exx])
    cauchy = A @ S @ A.T / np.linalg.det(A)
    expected = np.sqrt(0.5 * ((cauchy[0, 0] - cauchy[1, 1]) ** 2 + (cauchy[1, 1] - cauchy[2, 2]) ** 2
                              + (cauchy[2, 2] - cauchy[0, 0]) ** 2))
    assert von_mises(sigma) == pytest.approx(np.full(len(tets), expected), rel=1e-9)


def test_a_gmsh_tet_mesh_written_by_meshio_runs(tmp_path):
    """A tet mesh in Gmsh's format becomes level 0 as it is (vertex positions and tet count
    kept, unused points dropped), runs, and exports as linear VTK tets; a file of triangles
    only and a folded mesh are refused naming the file."""
    vertices, tets = box_mesh((2, 2, 2), (0.2, 0.2, 0.2), origin=(-0.1, 0.05, -0.1))
    rng = np.random.default_rng(3)
    interior = np.all(np.abs(vertices - [0.0, 0.15, 0.0]) < 0.09, axis=1)
    vertices[interior] += rng.uniform(-0.02, 0.02, (interior.sum(), 3))   # no longer a grid
    points = np.vstack([vertices, [[5.0, 5.0, 5.0]]])   # a geometry point no tet uses, as Gmsh writes
    path = tmp_path / "block.msh"
    meshio.write(path, meshio.Mesh(points, [("tetra", tets)]), file_format="gmsh22", binary=False)
    scene = Scene(name="gmsh_block", geometry=TetMesh.from_file(str(path)),
                  material=isotropic(E=1.0e5, nu=0.3, density=1000.0),
                  simulation=Simulation(frames=2, ground_height=0.0), levels=Levels(count=1, element="linear"))
    assert scene.geometry.vertices.shape == vertices.shape and scene.geometry.tets.shape == tets.shape
    init_taichi("cpu", "f32")   # main.py's start; this test may run alone
    run = sim.runner.Run(scene, cache_dir=None, log=lambda *_: None)
    assert np.allclose(run.tree.vertex_rest, vertices)
    stats = run.advance_frame()
    # free fall, before the ground: stats' momentum is M g t (symplectic Euler's velocity is
    # exact under constant gravity), its kinetic energy M (g t)^2 / 2, and nothing is strained
    mass, speed = 1000.0 * 0.2 ** 3, 9.81 * stats.time
    assert stats.energy["momentum"] == pytest.approx([0.0, -mass * speed, 0.0], rel=1e-5, abs=1e-9)
    assert stats.energy["kinetic"] == pytest.approx(0.5 * mass * speed ** 2, rel=1e-4)
    assert stats.energy["elastic"] < 1e-6 * stats.energy["kinetic"]
    assert set(stats.row()) >= {"kinetic_energy_J", "elastic_energy_J", "gravitational_energy_J",
                                "momentum_y", "angular_momentum_z"}
    run.check_health(run.advance_frame())
    mesh = volume_mesh(run)
    assert mesh.cells[0].type == "tetra" and len(mesh.cells[0].data) == len(tets)
    assert mesh.point_data["displacement"][:, 1].mean() < -1e-3, "the block does not fall"

    surface_only = tmp_path / "skin.vtu"
    meshio.write(surface_only, meshio.Mesh(vertices, [("triangle", tets[:, :3])]))
    with pytest.raises(SceneError, match="skin.vtu.*holds no tetrahedra"):
        TetMesh.from_file(str(surface_only))
    folded = vertices.copy()
    centre = np.flatnonzero(interior)[0]
    folded[centre] += [0.15, 0.0, 0.0]   # pushed through its neighbours' faces
    meshio.write(tmp_path / "folded.msh", meshio.Mesh(folded, [("tetra", tets)]), file_format="gmsh22", binary=False)
    bad = dataclasses.replace(scene, geometry=MeshFile(path=str(tmp_path / "folded.msh")))
    with pytest.raises(SceneError, match=r"folded.msh.*same side of their shared face"):
        sim.runner.prepare_body(bad, cache_dir=None, log=lambda *_: None)
