"""Elements behind one interface (STYLE.md 15): the force, mass, strain and surface code is
written against an element class, chosen once, never against one element order.

An element class provides:
  name, node_count;
  tet_nodes: a (T,) vector field of node_count vertex ids per tet (its nodes, in its order);
  mass_fraction(j): the share of the tet's mass lumped on node j (a ti.func, compile-time);
  shape_values(l): the node_count shape function values at barycentric coordinates l;
  strain(t): Voigt Green strain of tet t at the state's positions (what the level
      selection condition sees);
  strain_and_forces(t, k, node_force): tet t's strain into state.tet_strain[t] and its
      nodal forces into node_force[k, j] (k its slot in the active list);
  energy(t): StVK strain energy of tet t, J.
An element is built from the Model and the State it reads.
"""
from sim.elements.linear import LinearTet
from sim.elements.quadratic import QuadraticTet
from sim.elements.stress import (SIGMA_MIN, deformation_gradient, green_strain, stable_pk1, strain_voigt,
                                 stress_tensor, stvk_pk1, takes_svd_path, viscous_pk2)

__all__ = ["LinearTet", "QuadraticTet", "SIGMA_MIN", "deformation_gradient", "green_strain", "stable_pk1", "strain_voigt",
           "stress_tensor", "stvk_pk1", "takes_svd_path", "viscous_pk2"]
