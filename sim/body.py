"""From a scene to the numpy description of the body: the tree, per-tet constants, masses.

Everything here runs once at start-up, vectorised; the run time only sees the arrays.
"""
import os
from dataclasses import dataclass

import numpy as np

from hierarchy.memory import MEMORY_LIMIT_BYTES, estimate_memory
from hierarchy.mesh import MeshError, box_mesh, is_tet_mesh_file, load_surface, load_tet_mesh, voxelized_mesh
from hierarchy.tree import build_hierarchy, estimate_tet_count
from sim.scene import Box, MeshFile, Regions, SceneError, Sphere, TetMesh


def level0_mesh(geometry, scene_dir=".", log=print):
    """(vertices, tets, surface or None, name for messages) of the scene's level-0 mesh."""
    if isinstance(geometry, Box):
        vertices, tets = box_mesh(geometry.cells, geometry.size, geometry.cube_split, geometry.origin)
        return vertices, tets, None, "Box"
    if isinstance(geometry, Sphere):
        import trimesh
        surface = trimesh.creation.icosphere(geometry.subdivisions, radius=geometry.radius)
        surface.apply_translation(geometry.center)
        return (*voxelized_mesh(surface, geometry.pitch, name="Sphere"), "Sphere")
    if isinstance(geometry, MeshFile):
        path = geometry.path if os.path.isabs(geometry.path) else os.path.join(scene_dir, geometry.path)
        name = f"MeshFile.path {path!r}"
        try:
            if is_tet_mesh_file(path):
                vertices, tets = load_tet_mesh(path)
                return vertices * geometry.scale + np.asarray(geometry.offset, dtype=np.float64), tets, None, name
            surface = load_surface(path, log)
        except MeshError as error:  # the file is the scene's field: say which
            raise SceneError(f"MeshFile.path: {error}") from None
        surface.apply_scale(geometry.scale)
        surface.apply_translation(geometry.offset)
        return (*voxelized_mesh(surface, geometry.pitch, name=name), name)
    if isinstance(geometry, TetMesh):
        return geometry.vertices, geometry.tets, None, f"TetMesh from {geometry.source!r}" if geometry.source else "TetMesh"
    raise SceneError(f"Scene.geometry: unsupported type {type(geometry).__name__}")


def build_tree(scene, scene_dir=".", log=print):
    """The hierarchy of the scene's body, refusing sizes that would not fit in memory."""
    vertices, tets, surface, name = level0_mesh(scene.geometry, scene_dir, log)
    element = scene.levels.element
    need = estimate_memory(len(tets), scene.levels.count, element)
    if need > MEMORY_LIMIT_BYTES:
        raise SceneError(
            f"Levels.count: {scene.levels.count} levels of {len(tets)} level-0 tets make "
            f"{estimate_tet_count(len(tets), scene.levels.count):,} tets, about {need / 2 ** 30:.1f} GiB "
            f"(limit {MEMORY_LIMIT_BYTES / 2 ** 30:.0f} GiB); use fewer levels or a coarser level 0")
    try:
        return build_hierarchy(vertices, tets, scene.levels.count, surface, name=name,
                               quadratic=element == "quadratic")
    except MeshError as error:
        raise SceneError(f"Scene.geometry: {error}") from None


def group_sum(values, group):
    """Sum consecutive blocks of ``group`` rows: (n * group, ...) -> (n, ...)."""
    return values.reshape(-1, group, *values.shape[1:]).sum(axis=1)


@dataclass
class BodyMaterials:
    """Per finest tet: C (Tf, 6, 6) Pa, D (Tf, 6, 6) Pa s, material index (Tf,);
    per tet of every level: density (T,) kg/m^3 (mass-weighted over its finest descendants)."""
    fine_C: np.ndarray
    fine_D: np.ndarray
    fine_material: np.ndarray
    tet_density: np.ndarray
    max_wave_speed: float


def body_materials(scene, tree):
    finest = tree.finest_level
    start, count = tree.level_tet_start[finest], tree.level_tet_count[finest]
    materials = scene.materials
    if isinstance(scene.material, Regions):
        centroids = tree.vertex_rest[tree.level_tets(finest)].mean(axis=1)
        index = np.asarray(scene.material.region(centroids)).astype(np.int64).reshape(-1)
        if index.shape != (count,):
            raise SceneError(f"Regions.region: must return one index per position, got shape {index.shape}")
        if index.min() < 0 or index.max() >= len(materials):
            raise SceneError(f"Regions.region: indices must lie in 0..{len(materials) - 1}, "
                             f"got {index.min()}..{index.max()}")
    else:
        index = np.zeros(count, dtype=np.int64)
    C_table = np.stack([m.C for m in materials])
    D_table = np.stack([m.D for m in materials])
    rho_table = np.array([m.density for m in materials])
    fine_volume = tree.tet_rest_volume[start:start + count]
    fine_mass = rho_table[index] * fine_volume
    density = np.empty(tree.tet_count)
    for level in range(tree.level_count):
        group = 8 ** (finest - level)
        s, c = tree.level_tet_start[level], tree.level_tet_count[level]
        density[s:s + c] = group_sum(fine_mass, group) / tree.tet_rest_volume[s:s + c]
    wave = max(m.max_wave_speed() for m in materials)
    return BodyMaterials(C_table[index], D_table[index], index.astype(np.int32), density, wave)


# Headroom kept below the float type's limits: forces, accelerations and energies are
# products of these quantities with strains and dt, and must stay normal numbers.
PRECISION_HEADROOM = 1e6


def check_precision(tree, materials, tet_C, dtype=None):
    """SceneError when the body's masses or forces would underflow or overflow the fields'
    float type (the default_fp of ti.init; f32's normal range is 1.2e-38 .. 3.4e38)."""
    if dtype is None:
        import taichi as ti
        dtype = np.float64 if ti.lang.impl.current_cfg().default_fp == ti.f64 else np.float32
    info = np.finfo(dtype)
    lightest = float(np.min(materials.tet_density * tree.tet_rest_volume)) / 36.0   # a corner's lumped share
    heaviest_force = float(np.abs(tet_C).max() * np.max(tree.tet_rest_volume) ** (2.0 / 3.0))
    name = "f64" if dtype == np.float64 else "f32"
    if lightest < info.tiny * PRECISION_HEADROOM:
        raise SceneError(f"Scene.geometry: the lightest node mass {lightest:.3g} kg underflows {name} "
                         f"(smallest normal {info.tiny:.3g}); a body this small needs --precision f64, or metres")
    if heaviest_force > float(info.max) / PRECISION_HEADROOM or heaviest_force / lightest > float(info.max) / PRECISION_HEADROOM:
        raise SceneError(f"Scene.geometry: element forces near {heaviest_force:.3g} N overflow {name} "
                         f"(largest {info.max:.3g}); use --precision f64, or check the units of the body and material")
