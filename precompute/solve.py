"""Batched relaxation of homogenization sub-problems (paper 4.1, docs/method.md).

A sub-problem is the finest-level descendants of one coarse tet T, as elements of the
run's order (4-node or 10-node tets). Every fine node on T's boundary follows
x = (I + alpha H) X; the interior nodes relax to static equilibrium. Many sub-problems and many load cases are
stacked into one block-diagonal sparse system, so each Newton iteration is a
handful of vectorised NumPy passes and one sparse factorisation.

Coordinates are normalised per sub-problem (centred on T, divided by T's
longest edge): strains and stresses do not depend on the scale.
"""
from dataclasses import dataclass

import numpy as np
import scipy.sparse
import scipy.sparse.linalg

from hierarchy.shape import quadrature
from hierarchy.tree import barycentric
from precompute import fem

# A fine node lies on T's boundary when one of its barycentric coordinates is below this.
BOUNDARY_TOL = 1e-9
# Below this det F (at any quadrature point) a fine tet counts as collapsed: the sample (and every larger one) is dropped.
MIN_DET_F = 1e-3
MAX_NEWTON = 30
MAX_HALVINGS = 12
# Newton stops when |interior residual| <= RESIDUAL_TOL * |element forces|: the sampled stress
# deviations are then good to 5e-7 of the stress (measured against 1e-10 on the stiff/soft
# block), far below any linear_tol, for one or two fewer iterations than 1e-8.
RESIDUAL_TOL = 1e-6
# A line-search step is accepted when the energy does not rise by more than this (relative) roundoff.
ENERGY_SLACK = 1e-12
# Cases with at most this many interior dofs are solved as a stack of dense blocks (one
# batched LU, many times faster than a sparse factorisation of the block-diagonal system);
# larger ones as one sparse system, whose fill stays local.
DENSE_MAX_DOFS = 400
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

    rest: (nv, 3) node positions; tets: (ne, n) local node indices, n = 4 (linear) or 10
    (quadratic: corners, then edge midpoints); material: (ne,) ids into the material table;
    boundary: (nv,) bool;
    scale: the tet's longest edge, metres (lengths were divided by it); tet: its row in the tree.
    """
    rest: np.ndarray
    tets: np.ndarray
    material: np.ndarray
    boundary: np.ndarray
    scale: float
    tet: int


def extract_subproblem(tree, tet, material_ids):
    """The sub-problem of coarse tet ``tet``; material_ids: (T_finest,) per finest tet. Its
    elements have the tree's order: 10-node tets in a quadratic tree, else 4-node ones."""
    finest = tree.finest_level
    a, b = tree.descendants(tet, finest)
    nodes = tree.tet_nodes if tree.quadratic else tree.tet_vertices
    vertices, local = np.unique(nodes[a:b], return_inverse=True)
    corners = tree.vertex_rest[tree.tet_vertices[tet]]
    edges = corners[[1, 2, 3, 2, 3, 3]] - corners[[0, 0, 0, 1, 1, 2]]
    scale = float(np.linalg.norm(edges, axis=1).max())
    points = tree.vertex_rest[vertices]
    bary = barycentric(points, np.broadcast_to(corners, (len(points), 4, 3)))
    if bary.min() < -1e-6:
        raise ValueError(f"precompute: tet {tet}: a finest descendant lies outside it (the tree is not nested)")
    start = tree.level_tet_start[finest]
    return SubProblem(rest=(points - corners.mean(axis=0)) / scale, tets=local.reshape(b - a, -1),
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
        self.node_count = self.tets.shape[1]  # per element
        try:
            self.G, self.weight = quadrature(self.rest[self.tets[:, :4]], quadratic=self.node_count == 10)
        except ValueError as error:
            raise ValueError(f"precompute: sub-problem {error}") from None
        self.case_volume = np.bincount(self.elem_case, self.weight.sum(axis=1), minlength=self.case_count)

        # Interior degrees of freedom, numbered vertex by vertex (so each case's are contiguous).
        interior = ~self.boundary
        vertex_dof = np.where(interior, np.cumsum(interior) - 1, -1)
        self.dof_count = 3 * int(interior.sum())
        self.dof_vertex = np.repeat(np.flatnonzero(interior), 3)
        self.dof_case = self.vertex_case[self.dof_vertex]
        local_dof = np.where(vertex_dof[self.tets][..., None] >= 0,
                             3 * vertex_dof[self.tets][..., None] + np.arange(3), -1).reshape(len(self.tets), -1)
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
        # Each case's dofs are contiguous: block c is rows case_dof_start[c] .. + its count.
        case_dofs = np.bincount(self.dof_case, minlength=self.case_count)
        self.case_dof_start = np.concatenate([[0], np.cumsum(case_dofs)[:-1]])
        self.block = int(case_dofs.max(initial=0))
        self.dense = self.block <= DENSE_MAX_DOFS
        if self.dense:  # position of each matrix entry in a (cases, block, block) stack
            case = self.dof_case[keys % max(self.dof_count, 1)]
            local_row = keys % max(self.dof_count, 1) - self.case_dof_start[case]
            local_col = keys // max(self.dof_count, 1) - self.case_dof_start[case]
            self.dense_pos = (case * self.block + local_row) * self.block + local_col
            self.dof_local = np.arange(self.dof_count) - self.case_dof_start[self.dof_case]
            padding = np.ones((self.case_count, self.block), dtype=bool)
            padding[self.dof_case, self.dof_local] = False
            self.padding = padding

    def solve(self, element_hessians, rhs, identity_dofs=None):
        """Solve K u = rhs (dof_count, k) with K assembled from the coupled elements'
        (E_c, 3n, 3n) blocks; identity_dofs (dof_count,) bool: rows replaced by the identity
        (rhs must be 0 there). Raises RuntimeError when K is singular."""
        data = np.bincount(self.hess_dst, element_hessians.reshape(-1)[self.hess_src], minlength=len(self.csc_indices))
        if identity_dofs is not None:
            data[self.diag_pos[identity_dofs]] = 1.0
        if not self.dense:
            K = scipy.sparse.csc_matrix((data, self.csc_indices, self.csc_indptr), shape=(self.dof_count,) * 2)
            return scipy.sparse.linalg.splu(K).solve(rhs)
        blocks = np.zeros(self.case_count * self.block ** 2)
        blocks[self.dense_pos] = data
        blocks = blocks.reshape(self.case_count, self.block, self.block)
        blocks[self.padding[:, :, None] & np.eye(self.block, dtype=bool)] = 1.0  # padding rows: identity
        b = np.zeros((self.case_count, self.block, rhs.shape[1]))
        b[self.dof_case, self.dof_local] = rhs
        try:
            u = np.linalg.solve(blocks, b)
        except np.linalg.LinAlgError as error:
            raise RuntimeError(str(error)) from None
        return u[self.dof_case, self.dof_local]

    def gather(self, element_vectors):
        """Assemble coupled elements' (E_c, 3n, ...) vectors onto the interior dofs."""
        flat = element_vectors.reshape(len(self.coupled) * 3 * self.node_count, -1)[self.grad_src]
        return np.stack([np.bincount(self.grad_dst, flat[:, i], minlength=self.dof_count)
                         for i in range(flat.shape[1])], axis=1)

    def case_mean(self, values):
        """Volume average per case of values at the quadrature points (E, Q, ...)."""
        weighted = np.einsum("eq,eq...->e...", self.weight, values)
        trailing = weighted.shape[1:]
        weighted = weighted.reshape(len(values), -1)
        sums = np.stack([np.bincount(self.elem_case, weighted[:, i], minlength=self.case_count)
                         for i in range(weighted.shape[1])], axis=1)
        return (sums / self.case_volume[:, None]).reshape(self.case_count, *trailing)

    def case_sum(self, values):
        return np.bincount(self.elem_case, values, minlength=self.case_count)

    def affine(self, displacement_gradient):
        """Positions (Nv, 3) of x = (I + H_case) X for per-case H (cases, 3, 3)."""
        return self.rest + np.einsum("vij,vj->vi", displacement_gradient[self.vertex_case], self.rest)


def _linear_stiffness(batch, C):
    """(E_c, 3n, 3n) small-strain stiffness of the coupled elements (StVK Hessian at rest)."""
    c = batch.coupled
    identity = np.broadcast_to(np.eye(3), batch.G[c].shape[:2] + (3, 3))
    return fem.element_hessian(identity, batch.G[c], batch.weight[c], C[c], np.zeros(identity.shape[:2] + (6,)))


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
        u_elem = u[batch.tets[batch.coupled]].reshape(len(batch.coupled), 3 * batch.node_count, 6)
        residual = batch.gather(np.einsum("eab,ebk->eak", K, u_elem))
        solution = batch.solve(K, -residual)
        u[batch.dof_vertex, np.tile(np.arange(3), batch.dof_count // 3)] = solution
    grad_u = np.einsum("eaik,eqaj->eqkij", u[batch.tets], batch.G)  # (E, Q, 6 bases, 3, 3)
    strain = fem.voigt_from_tensor(0.5 * (grad_u + np.swapaxes(grad_u, -1, -2)), engineering=True)
    stress = np.einsum("eIJ,eqkJ->eqkI", C, strain)  # (E, Q, basis, Voigt)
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

    def evaluate(positions, cases):
        """Element rows of the cases in mask ``cases``, their states, and per case the energy and
        whether a tet collapsed (cases outside the mask: 0 and False)."""
        rows = np.flatnonzero(cases[batch.elem_case])
        energy, gradient, F, P, Sv = fem.element_state(positions[batch.tets[rows]], batch.G[rows],
                                                       batch.weight[rows], C[rows])
        case = batch.elem_case[rows]
        collapsed = np.bincount(case, (fem.determinant(F) <= MIN_DET_F).any(axis=1), minlength=batch.case_count) > 0
        return rows, dict(energy=energy, gradient=gradient, F=F, P=P, Sv=Sv), \
            np.bincount(case, energy, minlength=batch.case_count), collapsed

    rows, values, energy, collapsed = evaluate(x, ~broken)  # skipped cases are never evaluated
    state = {name: np.zeros((len(batch.tets),) + value.shape[1:]) for name, value in values.items()}
    for name, value in values.items():
        state[name][rows] = value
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
        dofs = 3 * batch.node_count
        hessians = np.zeros((len(c), dofs, dofs))
        rows = np.flatnonzero(active[batch.elem_case[c]])
        e = c[rows]
        hessians[rows] = fem.element_hessian(state["F"][e], batch.G[e], batch.weight[e], C[e], state["Sv"][e])
        try:
            step = batch.solve(hessians, -g[:, None], identity_dofs=frozen)[:, 0]
        except RuntimeError:  # singular tangent: the cases that caused it cannot be told apart
            broken |= active
            break
        # Backtracking per case: halve the step where the energy rises or a tet collapses; only
        # the cases still pending are evaluated again.
        t = np.ones(batch.case_count)
        pending = active.copy()
        for _ in range(MAX_HALVINGS):
            trial = x.copy()
            trial[batch.dof_vertex, dof_component] += t[batch.dof_case] * step
            rows, trial_state, trial_energy, trial_collapsed = evaluate(trial, pending)
            accept = pending & ~trial_collapsed & (trial_energy <= energy + ENERGY_SLACK * np.abs(energy) + 1e-300)
            x[accept[batch.vertex_case]] = trial[accept[batch.vertex_case]]
            taken = accept[batch.elem_case[rows]]
            for name, value in trial_state.items():
                state[name][rows[taken]] = value[taken]
            energy = np.where(accept, trial_energy, energy)
            pending &= ~accept
            if not pending.any():
                break
            t[pending] *= 0.5
        broken |= pending
    if batch.dof_count:
        broken |= ~done
    return Relaxed(positions=x, converged=~broken, energy=energy, P_avg=batch.case_mean(state["P"]))
