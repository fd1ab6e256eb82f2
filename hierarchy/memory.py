"""How much memory a hierarchy's Taichi arrays will take, known before anything is built.

Next to the hierarchy so that both the scene check (sim/scene.py) and the tree builder
(sim/body.py) can refuse a body that would not fit, without importing each other.
"""
from hierarchy.tree import estimate_tet_count

# Rough bytes per tetrahedron and per vertex of all Taichi arrays, for the memory estimate.
BYTES_PER_TET = 220
# A quadratic tet adds its 10 node ids, 10 nodal forces, a 10-entry gather list and 4
# quadrature-point strains.
BYTES_PER_QUADRATIC_TET = 500
BYTES_PER_VERTEX = 120
MEMORY_LIMIT_BYTES = 8 * 2 ** 30


def estimate_vertex_count(tet_count, element="linear"):
    """Vertices of a tree with ``tet_count`` tets over all levels: about tets / 4; a quadratic
    tree adds its finest tets' edge midpoints (7/6 edges per Kuhn tet, 7/8 of all tets)."""
    return tet_count // 4 + (tet_count * 49 // 48 if element == "quadratic" else 0)


def estimate_memory(level0_tet_count, levels, element="linear"):
    """Bytes the arrays of a hierarchy will take."""
    tets = estimate_tet_count(level0_tet_count, levels)
    per_tet = BYTES_PER_QUADRATIC_TET if element == "quadratic" else BYTES_PER_TET
    return tets * per_tet + estimate_vertex_count(tets, element) * BYTES_PER_VERTEX
