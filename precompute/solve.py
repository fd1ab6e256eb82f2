"""Batched relaxation of homogenization sub-problems (paper 4.1, DESIGN.md 5).

A sub-problem is the finest-level descendants of one coarse tet T. Every fine
vertex on T's boundary follows x = (I + alpha H) X; the interior vertices
relax to static equilibrium. Many sub-problems and many load cases are
stacked into one block-diagonal sparse system, so each Newton iteration is a
handful of vectorised NumPy passes and one sparse factorisation.

Coordinates are normalised per sub-problem (centred on T, divided by T's
longest edge): strains and stresses do not depend on the scale.
"""
from dataclasses import dataclass

import numpy as np
import scipy.sparse
import scipy.sparse.linalg

from hierarchy.tree import barycentric
from precompute import fem

# A fine vertex lies on T's boundary when one of its barycentric coordinates is below this.
BOUNDARY_TOL = 1e-9
# Below this det F a fine tet counts as collapsed: the sample (and every larger one) is dropped.
MIN_DET_F = 1e-3
MAX_NEWTON = 30
MAX_HALVINGS = 12
# Newton stops when |interior residual| <= RESIDUAL_TOL * |element forces|: the averaged stress is
# then good to ~1e-9 relative (measured against 1e-10), far below any linear_tol, for one fewer iteration.
RESIDUAL_TOL = 1e-8
# A line-search step is accepted when the energy does not rise by more than this (relative) roundoff.
ENERGY_SLACK = 1e-12
# Basis index (Voigt slot) -> engineering strain of the paper's basis tensor: 2 for the shears.
BASIS_ENGINEERING = np.array([1.0, 1.0, 1.0, 2.0, 2.0, 2.0])


def basis_tensor(slot):
    """The paper's basis H (3, 3) for a Voigt slot: unit xx/yy/zz, or unit ij + unit ji."""
    i, j = fem.VOIGT_PAIRS[slot]
    H = np.zeros((3, 3))
    H[i, j] = H[j, i] = 1.0
    return H


BASES = np.stack([basis_tensor(slot) for slot in range(6)])


@dataclass
class SubProblem:
    """Finest descendants of one coarse tet, in normalised coordinates.

    rest: (nv, 3) vertex positions; tets: (ne, 4) local vertex indices;
    material: (ne,) ids into the material table; boundary: (nv,) bool;
    scale: the tet's longest edge, metres (lengths were divided by it); tet: its row in the tree.
    """
    rest: np.ndarray
    tets: np.ndarray
    material: np.ndarray
    boundary: np.ndarray
    scale: float
    tet: int


def extract_subproblem(tree, tet, material_ids):
    """The sub-problem of coarse tet ``tet``; material_ids: (T_finest,) per finest tet."""
    finest = tree.finest_level
    a, b = tree.descendants(tet, finest)
    vertices, local = np.unique(tree.tet_vertices[a:b], return_inverse=True)
    corners = tree.vertex_rest[tree.tet_vertices[tet]]
    edges = corners[[1, 2, 3, 2, 3, 3]] - corners[[0, 0, 0, 1, 1, 2]]
    scale = float(np.linalg.norm(edges, axis=1).max())
    points = tree.vertex_rest[vertices]
    bary = barycentric(points, np.broadcast_to(corners, (len(points), 4, 3)))
    if bary.min() < -1e-6:
        raise ValueError(f"precompute: tet {tet}: a finest descendant lies outside it (the tree is not nested)")
    start = tree.level_tet_start[finest]
    return SubProblem(rest=(points - corners.mean(axis=0)) / scale, tets=local.reshape(-1, 4),
                      material=material_ids[a - start:b - start], boundary=bary.min(axis=1) < BOUNDARY_TOL,
                      scale=scale, tet=int(tet))


class Batch:
    """Copies of several sub-problems stacked into one system; each copy is one load case.

    problems: list of SubProblem; copies: load cases per sub-problem. Case c = p * copies + j.
    """

    def __init__(self, problems, copies):
        self.problem_count = len(problems)
        self.case_count = len(problems) * copies
        rest, tets, material, boundary, vertex_case, elem_case = [], [], [], [], [], []
        offset = 0
        for p, problem in enumerate(problems):
            for j in range(copies):
                case = p * copies + j
                rest.append(problem.rest)
                tets.append(problem.tets + offset)
                material.append(problem.material)
                boundary.append(problem.boundary)
                vertex_case.append(np.full(len(problem.rest), case))
                elem_case.append(np.full(len(problem.tets), case))
                offset += len(problem.rest)
        self.rest = np.concatenate(rest)
        self.tets = np.concatenate(tets)
        self.material = np.concatenate(material)
        self.boundary = np.concatenate(boundary)
        self.vertex_case = np.concatenate(vertex_case)
        self.elem_case = np.concatenate(elem_case)
        self.G, self.volume = fem.shape_gradients(self.rest[self.tets])
        self.case_volume = np.bincount(self.elem_case, self.volume, minlength=self.case_count)

        # Interior degrees of freedom, numbered vertex by vertex (so each case's are contiguous).
        interior = ~self.boundary
        vertex_dof = np.where(interior, np.cumsum(interior) - 1, -1)
        self.dof_count = 3 * int(interior.sum())
        self.dof_vertex = np.repeat(np.flatnonzero(interior), 3)
        self.dof_case = self.vertex_case[self.dof_vertex]
        local_dof = np.where(vertex_dof[self.tets][..., None] >= 0,
                             3 * vertex_dof[self.tets][..., None] + np.arange(3), -1).reshape(-1, 12)
        # Only elements with an interior vertex enter the matrix.
        self.coupled = np.flatnonzero((local_dof >= 0).any(axis=1))
        local_dof = local_dof[self.coupled]
        has = local_dof >= 0
        self.grad_src = np.flatnonzero(has)
        self.grad_dst = local_dof[has]
        pair = has[:, :, None] & has[:, None, :]
        self.hess_src = np.flatnonzero(pair)
        rows = np.broadcast_to(local_dof[:, :, None], pair.shape)[pair]
        cols = np.broadcast_to(local_dof[:, None, :], pair.shape)[pair]
        keys, self.hess_dst = np.unique(cols.astype(np.int64) * max(self.dof_count, 1) + rows,
                                        return_inverse=True)  # sorted by column, then row: CSC order
        self.csc_indices = (keys % max(self.dof_count, 1)).astype(np.int32)
        self.csc_indptr = np.concatenate([[0], np.cumsum(np.bincount(keys // max(self.dof_count, 1),
                                                                     minlength=self.dof_count))]).astype(np.int32)
        self.diag_pos = np.searchsorted(keys, np.arange(self.dof_count) * (self.dof_count + 1))

    def matrix(self, element_hessians, identity_dofs=None):
        """Sparse (dof_count, dof_count) CSC matrix of the coupled elements' (E_c, 12, 12) blocks."""
        data = np.bincount(self.hess_dst, element_hessians.reshape(-1)[self.hess_src], minlength=len(self.csc_indices))
        if identity_dofs is not None:
            data[self.diag_pos[identity_dofs]] = 1.0
        return scipy.sparse.csc_matrix((data, self.csc_indices, self.csc_indptr),
                                       shape=(self.dof_count, self.dof_count))

    def gather(self, element_vectors):
        """Assemble coupled elements' (E_c, 12, ...) vectors onto the interior dofs."""
        flat = element_vectors.reshape(len(self.coupled) * 12, -1)[self.grad_src]
        return np.stack([np.bincount(self.grad_dst, flat[:, i], minlength=self.dof_count)
                         for i in range(flat.shape[1])], axis=1)

    def case_mean(self, values):
        """Volume average per case of per-element values (E, ...)."""
        weighted = (self.volume.reshape(-1, *[1] * (values.ndim - 1)) * values).reshape(len(values), -1)
        sums = np.stack([np.bincount(self.elem_case, weighted[:, i], minlength=self.case_count)
                         for i in range(weighted.shape[1])], axis=1)
        return (sums / self.case_volume[:, None]).reshape(self.case_count, *values.shape[1:])

    def case_sum(self, values):
        return np.bincount(self.elem_case, values, minlength=self.case_count)

    def affine(self, displacement_gradient):
        """Positions (Nv, 3) of x = (I + H_case) X for per-case H (cases, 3, 3)."""
        return self.rest + np.einsum("vij,vj->vi", displacement_gradient[self.vertex_case], self.rest)


def _linear_stiffness(batch, C):
    """(E_c, 12, 12) small-strain stiffness of the coupled elements (StVK Hessian at rest)."""
    c = batch.coupled
    identity = np.broadcast_to(np.eye(3), (len(c), 3, 3))
    B = fem.strain_matrix(identity, batch.G[c])
    return batch.volume[c, None, None] * (np.swapaxes(B, 1, 2) @ (C[c] @ B))


def linear_homogenize(problems, stiffness, regulariser=None):
    """Coarse 6x6 of each sub-problem from a linear relaxation (exact in the linear regime).

    stiffness: (M, 6, 6) per material id (C, or D for the viscosity). The interior
    displacement minimises the energy of ``stiffness`` (+ ``regulariser`` (M, 6, 6),
    a small multiple of C that makes the solve unique when D is only semi-definite:
    any minimiser gives the same stresses, by positive semi-definiteness).
    Column j = volume-averaged stress / (engineering strain of basis j).
    Returns (P, 6, 6).
    """
    batch = Batch(problems, copies=1)
    C = stiffness[batch.material]
    solve_C = C if regulariser is None else C + regulariser[batch.material]
    # Boundary displacement of the 6 bases at unit alpha: u = H X on every vertex, interior solved below.
    u = np.einsum("kij,vj->vik", BASES, batch.rest)  # (Nv, 3, 6)
    u[~batch.boundary] = 0.0
    if batch.dof_count:
        K = _linear_stiffness(batch, solve_C)
        u_elem = u[batch.tets[batch.coupled]].reshape(len(batch.coupled), 12, 6)
        residual = batch.gather(np.einsum("eab,ebk->eak", K, u_elem))
        solution = scipy.sparse.linalg.splu(batch.matrix(K)).solve(-residual)
        u[batch.dof_vertex, np.tile(np.arange(3), batch.dof_count // 3)] = solution
    grad_u = np.einsum("eaik,eaj->ekij", u[batch.tets], batch.G)  # (E, 6 bases, 3, 3)
    strain = fem.voigt_from_tensor(0.5 * (grad_u + np.swapaxes(grad_u, 2, 3)), engineering=True)
    stress = np.einsum("eIJ,ekJ->ekI", C, strain)  # (E, basis, Voigt)
    mean = batch.case_mean(stress)  # (P, basis, Voigt)
    return np.swapaxes(mean, 1, 2) / BASIS_ENGINEERING  # column = basis


@dataclass
class Relaxed:
    """Equilibrium of each case: positions (Nv, 3); converged (cases,) bool (False: collapsed or
    Newton failed); energy (cases,) in normalised units; P_avg (cases, 3, 3)."""
    positions: np.ndarray
    converged: np.ndarray
    energy: np.ndarray
    P_avg: np.ndarray


def relax(batch, C, displacement_gradient, guess=None, skip=None):
    """Static StVK equilibrium of every case with its boundary on x = (I + H_case) X.

    C: (E, 6, 6) per element; displacement_gradient: (cases, 3, 3);
    guess: (Nv, 3) initial positions (boundary overwritten), default the affine map;
    skip: (cases,) bool, cases not to solve (reported not converged).
    Newton on the interior vertices with a per-case backtracking line search on the energy.
    """
    target = batch.affine(displacement_gradient)
    x = target.copy() if guess is None else np.where(batch.boundary[:, None], target, guess)
    broken = np.zeros(batch.case_count, dtype=bool) if skip is None else skip.copy()
    done = np.zeros(batch.case_count, dtype=bool)
    dof_component = np.tile(np.arange(3), batch.dof_count // 3)

    def evaluate(positions):
        energy, gradient, F, P, Sv = fem.element_state(positions[batch.tets], batch.G, batch.volume, C)
        state = dict(energy=energy, gradient=gradient, F=F, P=P, Sv=Sv)
        collapsed = np.bincount(batch.elem_case, fem.determinant(F) <= MIN_DET_F, minlength=batch.case_count) > 0
        return state, batch.case_sum(energy), collapsed

    state, energy, collapsed = evaluate(x)
    broken |= collapsed
    for _ in range(MAX_NEWTON):
        if batch.dof_count == 0:
            break
        c = batch.coupled
        g = batch.gather(state["gradient"][c])[:, 0]
        # Converged when the interior residual is tiny against the element forces that make it up.
        reference = batch.case_sum(np.sum(state["gradient"] ** 2, axis=1))
        residual = np.bincount(batch.dof_case, g ** 2, minlength=batch.case_count)
        done |= ~broken & (residual <= RESIDUAL_TOL ** 2 * reference)
        active = ~done & ~broken
        if not active.any():
            break
        frozen = ~active[batch.dof_case]
        g[frozen] = 0.0
        hessians = np.zeros((len(c), 12, 12))
        rows = np.flatnonzero(active[batch.elem_case[c]])
        e = c[rows]
        hessians[rows] = fem.element_hessian(state["F"][e], batch.G[e], batch.volume[e], C[e], state["Sv"][e])
        try:
            step = scipy.sparse.linalg.splu(batch.matrix(hessians, identity_dofs=frozen)).solve(-g)
        except RuntimeError:  # singular tangent: the cases that caused it cannot be told apart
            broken |= active
            break
        # Backtracking per case: halve the step where the energy rises or a tet collapses.
        t = np.ones(batch.case_count)
        pending = active.copy()
        for _ in range(MAX_HALVINGS):
            trial = x.copy()
            trial[batch.dof_vertex, dof_component] += t[batch.dof_case] * step
            trial_state, trial_energy, trial_collapsed = evaluate(trial)
            ok = ~trial_collapsed & (trial_energy <= energy + ENERGY_SLACK * np.abs(energy) + 1e-300)
            accept = pending & ok
            if np.all(accept | ~pending):  # the other cases did not move: take the whole trial state
                x, state, energy = trial, trial_state, trial_energy
            else:
                x[accept[batch.vertex_case]] = trial[accept[batch.vertex_case]]
                per_element = accept[batch.elem_case]
                for name, value in trial_state.items():
                    state[name][per_element] = value[per_element]
                energy = np.where(accept, trial_energy, energy)
            pending &= ~ok
            if not pending.any():
                break
            t[pending] *= 0.5
        broken |= pending
    if batch.dof_count:
        broken |= ~done
    return Relaxed(positions=x, converged=~broken, energy=energy, P_avg=batch.case_mean(state["P"]))
