"""The model: what never changes during a run, uploaded once (docs/method.md).

Every level of the tree lives in the same flat arrays; ``level_vertex_start`` and the tets'
``tet_level`` say which rows belong to which level. T tets, N vertices, K distinct
constants, V vertex levels (one more than the element levels for quadratic elements).
"""
from dataclasses import dataclass

import numpy as np

from sim.arrays import as_real, upload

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


def vertex_constraints(tree):
    """(masters (N, m) int32, weights (N, m)) of each vertex's hanging constraint: its value
    when it hangs is sum_j weights[j] q[masters[j]]. Linear elements: the parent edge's ends,
    half each; quadratic: the coarse element's quadratic trace (hierarchy.tree)."""
    if tree.quadratic:
        return tree.vertex_master, tree.vertex_master_weight
    return tree.vertex_parent_edge, np.where(tree.vertex_parent_edge >= 0, 0.5, 0.0)


class Model:
    """The static arrays of one body: the tree, rest shapes, constants, masses, fixed vertices.

    tree: hierarchy.tree.Hierarchy; constants: Constants; tet_density: (T,) kg/m^3;
    fixed: (N,) bool, vertices held at their rest positions. Arrays:
      tet_nodes (T,) node_count ints: its vertices in the element's order (corners first);
      tet_level, tet_parent (-1 at level 0), tet_first_child (-1 at the finest; children
        contiguous), tet_constants (a row of the constants tables) (T,) ints;
      tet_rest_volume (T,) m^3; tet_Dm_inv (T,) 3x3, 1/m; tet_mass (T,) kg, rho V;
      constants_C, constants_D (K,) 6x6, Pa and Pa s; constants_range (K, 2) 6: the Voigt
        admissible Green strain, its lower then upper bound; constants_stiffness (K,) Pa, the
        largest eigenvalue of C;
      vertex_rest (N,) 3, m; vertex_parent_edge (N,) 2 ints (-1 at level 0); vertex_level,
        vertex_fixed (N,) ints; vertex_master, vertex_master_weight (N,) m: the hanging
        constraint (vertex_constraints); level_vertex_start (V + 1,) ints.
    """

    def __init__(self, tree, constants, tet_density, fixed):
        self.tree = tree
        self.quadratic = tree.quadratic
        self.level_count, self.vertex_level_count = tree.level_count, tree.vertex_level_count
        self.tet_count, self.vertex_count = tree.tet_count, tree.vertex_count
        self.fixed = np.asarray(fixed, dtype=bool)
        self.tet_nodes = upload(tree.tet_nodes if tree.quadratic else tree.tet_vertices, "int", 1)
        self.tet_level = upload(tree.tet_level, "int")
        self.tet_parent = upload(tree.tet_parent, "int")
        self.tet_first_child = upload(tree.tet_first_child, "int")
        self.tet_rest_volume = upload(tree.tet_rest_volume)
        self.tet_Dm_inv = upload(tree.tet_Dm_inv, element_dims=2)
        self.tet_mass = upload(tet_density * tree.tet_rest_volume)
        self.tet_constants = upload(constants.tet_constants, "int")
        self.vertex_rest = upload(tree.vertex_rest, element_dims=1)
        self.vertex_parent_edge = upload(tree.vertex_parent_edge, "int", 1)
        self.vertex_level = upload(tree.vertex_level, "int")
        self.vertex_fixed = upload(self.fixed, "int")
        masters, weights = vertex_constraints(tree)
        self.vertex_master = upload(masters, "int", 1)
        self.vertex_master_weight = upload(weights, element_dims=1)
        self.level_vertex_start = upload(tree.level_vertex_start, "int")
        self.upload_constants(constants)

    def upload_constants(self, constants):
        """The constants tables from a Constants of the same body (tests change a body's materials so)."""
        self.constants_C = upload(constants.C, element_dims=2)
        self.constants_D = upload(constants.D, element_dims=2)
        self.constants_range = upload(np.stack([np.maximum(constants.lower, -UNBOUNDED),
                                                np.minimum(constants.upper, UNBOUNDED)], axis=1), element_dims=1)
        self.constants_stiffness = upload(np.linalg.eigvalsh(constants.C).max(axis=1))

    def set_upper_bounds(self, upper):
        """The upper bounds of every row's admissible strain to ``upper`` (6,) (tests: an empty
        range, which every strain fails)."""
        bounds = self.constants_range.to_numpy()
        bounds[:, 1] = upper
        self.constants_range.from_numpy(bounds)

    def set_one_material(self, C, D=None):
        """Every row to stiffness C (and viscosity D, if given), 6x6 each: for bodies of one
        material, so that one body serves several materials (the tests)."""
        rows = self.constants_C.shape[0]
        self.constants_C.from_numpy(as_real(np.broadcast_to(C, (rows, 6, 6))))
        if D is not None:
            self.constants_D.from_numpy(as_real(np.broadcast_to(D, (rows, 6, 6))))
        self.constants_stiffness.from_numpy(as_real(np.full(rows, np.linalg.eigvalsh(C).max())))

    def arrays(self):
        """{name: ndarray} of the model, for binding kernels (sim.launch)."""
        return {name: value for name, value in vars(self).items() if hasattr(value, "arr")}
