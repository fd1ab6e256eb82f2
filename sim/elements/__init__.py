"""Elements behind one interface: the force, mass, strain and surface code is written against
an element class, passed to kernels as a template argument, never against one element order.

An element class provides:
  name, node_count (nodes a tet), strain_count (columns of tet_strain);
  mass_fraction(j): the share of the tet's mass lumped on node j;
  shape_values(l): the node_count shape function values at barycentric coordinates l;
  forces(t, k, scale, x, v, tet_nodes, tet_Dm_inv, tet_rest_volume, tet_constants,
      constants_C, constants_D, constants_stiffness, tet_strain, node_force): tet t's strains
      into tet_strain[t, :] and its nodal forces times scale into node_force[k, :];
  mean_strain(t, x, tet_nodes, tet_Dm_inv): the tet's mean Voigt Green strain;
  energy(t, x, tet_nodes, tet_Dm_inv, tet_rest_volume, tet_constants, constants_C): StVK energy, J;
  node_strains(t, x, tet_nodes, tet_Dm_inv): (6, node_count) its own strain at its nodes.
"""
from sim.elements.linear import LinearTet
from sim.elements.quadratic import QuadraticTet
from sim.elements.stress import (SIGMA_MIN, deformation_gradient, green_strain, jacobi_svd, stable_pk1, strain_voigt,
                                 stress_tensor, stvk_pk1, takes_svd_path, viscous_pk2)

ELEMENTS = {element.name: element for element in (LinearTet, QuadraticTet)}

__all__ = ["ELEMENTS", "LinearTet", "QuadraticTet", "SIGMA_MIN", "deformation_gradient", "green_strain", "jacobi_svd",
           "stable_pk1", "strain_voigt", "stress_tensor", "stvk_pk1", "takes_svd_path", "viscous_pk2"]
