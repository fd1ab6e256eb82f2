"""The force pass: strain, stress and nodal forces of the active tets, then their sum per vertex.

Scratch arrays: node_force (T, node_count) 3, N, per active slot and node; f (N,) 3, N, per
vertex (sim.active_set's CSR gathers it in a fixed order, so sums repeat bitwise).
"""
import taichi as ti

from sim.pressure import add_pressure
from sim.slots import Count

nd = ti.types.ndarray()
tpl = ti.template()


@ti.func
def sum_over_nodes(element: tpl, i, first_slot, node_values: tpl, active_list: tpl, vertex_node_start: tpl,
                   vertex_nodes: tpl):
    """Sum of node_values[k, j] over the (active slot k, node j) pairs on vertex i, k >= first_slot."""
    per = ti.static(element.node_count)
    total = ti.Vector.zero(float, 3)
    for e in range(vertex_node_start[i], vertex_node_start[i + 1]):
        k = vertex_nodes[e] // per
        if k >= first_slot:
            total += node_values[k, vertex_nodes[e] % per]
    return total


@ti.func
def force_pass(element: tpl, first_slot, kick_finest, x: tpl, v: tpl, tet_nodes: tpl, tet_level: tpl,
               tet_Dm_inv: tpl, tet_rest_volume: tpl, tet_constants: tpl, constants_C: tpl, constants_D: tpl,
               constants_stiffness: tpl, tet_strain: tpl, node_force: tpl, tet_face_load: tpl, pressure_value: tpl,
               active_list: tpl, counts: tpl, needed_list: tpl, vertex_node_start: tpl, vertex_nodes: tpl, f: tpl):
    """Element strains (kept in tet_strain) and forces of the active slots from ``first_slot`` on
    (the active list runs coarse to fine), surface pressures included, then the sum per needed
    vertex into f. kick_finest >= 0: a multi-rate kick, each level-l tet's forces times
    2^(kick_finest - l), its step in finest steps (sim.schedule); -1: every force as it is."""
    for k in range(first_slot, counts[Count.ACTIVE]):
        t = active_list[k]
        scale = 1.0
        if kick_finest >= 0:
            scale = ti.cast(1 << (kick_finest - tet_level[t]), float)   # a power of two: exact
        element.forces(t, k, scale, x, v, tet_nodes, tet_Dm_inv, tet_rest_volume, tet_constants, constants_C,
                       constants_D, constants_stiffness, tet_strain, node_force)
        if counts[Count.PRESSURES] > 0:
            add_pressure(element, t, k, scale, x, tet_nodes, tet_face_load, pressure_value, node_force)
    for n in range(counts[Count.NEEDED]):
        i = needed_list[n]
        f[i] = sum_over_nodes(element, i, first_slot, node_force, active_list, vertex_node_start, vertex_nodes)


@ti.kernel
def compute_forces(element: ti.template(), first_slot: ti.i32, x: nd, v: nd, tet_nodes: nd, tet_level: nd,
                   tet_Dm_inv: nd, tet_rest_volume: nd, tet_constants: nd, constants_C: nd, constants_D: nd,
                   constants_stiffness: nd, tet_strain: nd, node_force: nd, tet_face_load: nd, pressure_value: nd,
                   active_list: nd, counts: nd, needed_list: nd, vertex_node_start: nd, vertex_nodes: nd, f: nd):
    """The force pass alone, the forces of the active slots from first_slot on as they are
    (tests and tools)."""
    force_pass(element, first_slot, -1, x, v, tet_nodes, tet_level, tet_Dm_inv, tet_rest_volume, tet_constants, constants_C,
               constants_D, constants_stiffness, tet_strain, node_force, tet_face_load, pressure_value, active_list,
               counts, needed_list, vertex_node_start, vertex_nodes, f)


@ti.kernel
def elastic_energy(element: ti.template(), x: nd, tet_nodes: nd, tet_Dm_inv: nd, tet_rest_volume: nd,
                   tet_constants: nd, constants_C: nd, active_list: nd, counts: nd) -> float:
    """StVK strain energy of the active set, J (no inversion treatment)."""
    total = 0.0
    for k in range(counts[Count.ACTIVE]):
        total += element.energy(active_list[k], x, tet_nodes, tet_Dm_inv, tet_rest_volume, tet_constants, constants_C)
    return total
