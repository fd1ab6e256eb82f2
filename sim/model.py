"""The model: what never changes during a run, uploaded once (DESIGN.md 4.2, 6).

Every level of the tree lives in the same flat fields; ``level_vertex_start`` and
the tets' ``tet_level`` say which rows belong to which level.
"""
from dataclasses import dataclass

import numpy as np
import taichi as ti

# A strain range wider than this counts as unbounded (the finest level has no condition).
UNBOUNDED = 1e30


@dataclass
class Constants:
    """Deduplicated per-tet constants: tet_constants (T,) indexes rows of the tables.

    C, D: (K, 6, 6) Voigt stiffness (Pa) and viscosity (Pa s); lower, upper: (K, 6)
    admissible Green strain range (the level selection condition, paper 4.1).
    """
    tet_constants: np.ndarray
    C: np.ndarray
    D: np.ndarray
    lower: np.ndarray
    upper: np.ndarray

    @staticmethod
    def from_per_tet(C, D, lower, upper):
        rows = np.concatenate([C.reshape(len(C), -1), D.reshape(len(D), -1), lower, upper], axis=1)
        _, first, inverse = np.unique(rows, axis=0, return_index=True, return_inverse=True)
        return Constants(inverse.astype(np.int32).reshape(-1), C[first], D[first], lower[first], upper[first])


CONSTANTS_MIN_ROWS = 8


def constants_capacity(rows):
    """Rows the constants tables get: the next power of two, at least CONSTANTS_MIN_ROWS.
    Taichi compiles a kernel per field layout, so bodies that differ only in how many distinct
    constants they have (one material or two, a regular or a jittered mesh: the fuzzer's
    random scenes, the tests' laminates) share compiled kernels; the extra rows are never read."""
    return max(CONSTANTS_MIN_ROWS, 1 << max(rows - 1, 0).bit_length())


def real_dtype():
    """The numpy dtype of the float fields under the current ti.init (f32 or f64)."""
    return np.float64 if ti.lang.impl.get_runtime().default_fp == ti.f64 else np.float32


@ti.data_oriented
class Model:
    """The static fields of one body: the tree, rest shapes, constants, masses, fixed vertices.

    tree: hierarchy.tree.Hierarchy; constants: Constants; tet_density: (T,) kg/m^3;
    fixed: (N,) bool, vertices held at their rest positions.
    """

    def __init__(self, tree, constants, tet_density, fixed):
        self.tree = tree
        self.level_count = tree.level_count
        self.tet_count, self.vertex_count = tree.tet_count, tree.vertex_count
        self.real_dtype = real_dtype()
        T, N = tree.tet_count, tree.vertex_count
        K = constants_capacity(len(constants.C))
        self.tet_vertices = ti.Vector.field(4, ti.i32, T)       # vertex indices, positively oriented
        self.tet_level = ti.field(ti.i32, T)
        self.tet_parent = ti.field(ti.i32, T)                    # -1 at level 0
        self.tet_first_child = ti.field(ti.i32, T)               # -1 at the finest level; children contiguous
        self.tet_rest_volume = ti.field(float, T)                # m^3
        self.tet_Dm_inv = ti.Matrix.field(3, 3, float, T)        # 1/m
        self.tet_mass = ti.field(float, T)                       # kg, rho V
        self.tet_constants = ti.field(ti.i32, T)                 # row of the constants tables
        self.constants_C = ti.Matrix.field(6, 6, float, K)       # Pa
        self.constants_D = ti.Matrix.field(6, 6, float, K)       # Pa s
        self.constants_lower = ti.Vector.field(6, float, K)      # admissible Green strain, Voigt
        self.constants_upper = ti.Vector.field(6, float, K)
        self.constants_stiffness = ti.field(float, K)            # Pa, largest eigenvalue of C
        self.vertex_rest = ti.Vector.field(3, float, N)          # m
        self.vertex_parent_edge = ti.Vector.field(2, ti.i32, N)  # -1 at level 0
        self.vertex_level = ti.field(ti.i32, N)
        self.vertex_fixed = ti.field(ti.i32, N)
        self.level_vertex_start = ti.field(ti.i32, len(tree.level_vertex_start))
        self.quadratic = tree.quadratic
        self.vertex_level_count = tree.vertex_level_count          # one more than level_count if quadratic
        if self.quadratic:
            self.tet_nodes = ti.Vector.field(10, ti.i32, T)      # corners, then edge nodes 01, 02, 03, 12, 13, 23
            # a vertex's quadratic interpolation from its grandparent: hanging constraint and refinement value
            self.vertex_master = ti.Vector.field(10, ti.i32, N)
            self.vertex_master_weight = ti.Vector.field(10, float, N)
        self.fixed = np.asarray(fixed, dtype=bool)
        self._upload(tree, constants, tet_density)

    def as_real(self, a):
        """``a`` as a contiguous array of the fields' float type, ready for from_numpy."""
        return np.ascontiguousarray(a, dtype=self.real_dtype)

    def upload_constants(self, constants):
        """The tables' rows from a Constants of the same body (the padding rows repeat the last)."""
        rows = np.arange(self.constants_C.shape[0]).clip(max=len(constants.C) - 1)
        self.constants_C.from_numpy(self.as_real(constants.C[rows]))
        self.constants_D.from_numpy(self.as_real(constants.D[rows]))
        self.constants_lower.from_numpy(self.as_real(np.maximum(constants.lower[rows], -UNBOUNDED)))
        self.constants_upper.from_numpy(self.as_real(np.minimum(constants.upper[rows], UNBOUNDED)))
        self.constants_stiffness.from_numpy(self.as_real(np.linalg.eigvalsh(constants.C[rows]).max(axis=1)))

    def set_one_material(self, C, D=None):
        """Every row to stiffness C (and viscosity D, if given), 6x6 each: for bodies of one
        material, so that one compiled body serves several materials (the tests)."""
        rows = self.constants_C.shape[0]
        self.constants_C.from_numpy(self.as_real(np.broadcast_to(C, (rows, 6, 6))))
        if D is not None:
            self.constants_D.from_numpy(self.as_real(np.broadcast_to(D, (rows, 6, 6))))
        self.constants_stiffness.from_numpy(self.as_real(np.full(rows, np.linalg.eigvalsh(C).max())))

    def _upload(self, tree, constants, tet_density):
        self.tet_vertices.from_numpy(tree.tet_vertices)
        self.tet_level.from_numpy(tree.tet_level)
        self.tet_parent.from_numpy(tree.tet_parent)
        self.tet_first_child.from_numpy(tree.tet_first_child)
        self.tet_rest_volume.from_numpy(self.as_real(tree.tet_rest_volume))
        self.tet_Dm_inv.from_numpy(self.as_real(tree.tet_Dm_inv))
        self.tet_mass.from_numpy(self.as_real(tet_density * tree.tet_rest_volume))
        self.tet_constants.from_numpy(constants.tet_constants)
        self.upload_constants(constants)
        self.vertex_rest.from_numpy(self.as_real(tree.vertex_rest))
        self.vertex_parent_edge.from_numpy(tree.vertex_parent_edge)
        self.vertex_level.from_numpy(tree.vertex_level)
        self.vertex_fixed.from_numpy(self.fixed.astype(np.int32))
        self.level_vertex_start.from_numpy(tree.level_vertex_start)
        if self.quadratic:
            self.tet_nodes.from_numpy(tree.tet_nodes)
            self.vertex_master.from_numpy(tree.vertex_master)
            self.vertex_master_weight.from_numpy(self.as_real(tree.vertex_master_weight))
