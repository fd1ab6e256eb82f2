"""The stable explicit time step of each level (docs/method.md, "Time stepping"), computed
once at set-up, and what a run of a given length costs in steps."""
import math
from dataclasses import dataclass

import numpy as np

from sim.elements import shape


def _viscous_factor(omega_tau_half):
    """sqrt(1 + z^2) - z: how much Kelvin-Voigt damping (ratio z on the highest mode)
    shortens the stable step of symplectic Euler."""
    z = np.maximum(omega_tau_half, 0.0)
    return np.sqrt(1.0 + z * z) - z


def _relaxation_time(C, D):
    """(T,) tau = lambda_max(D) / lambda_max(C), s."""
    stiffness = np.linalg.eigvalsh(C).max(axis=1)
    return np.linalg.eigvalsh(0.5 * (D + np.swapaxes(D, 1, 2))).max(axis=1) / stiffness, stiffness


def _per_level(tree, values):
    return np.array([values[tree.tet_level == level].min() for level in range(tree.level_count)])


def stable_dt_per_level(tree, C, D, density):
    """(L,) limits with viscosity and (L,) without, s, for the tree's element order: a bound
    per level, omega_max^2 <= max over its tets of lambda_max(M_e^-1 K_e) (the element
    eigenvalue inequality, with the element's lumped masses), dt = (2 / omega)(sqrt(1 + z^2)
    - z) with z = omega tau / 2, tau = lambda_max(D) / lambda_max(C). The eigenproblem is
    solved once per distinct tet class (shape up to scale and translation, constants,
    density): a box body has a handful.

    C, D: (T, 6, 6) per tet; density: (T,) kg/m^3."""
    frequency_squared = shape.max_frequency_squared if tree.quadratic else shape.linear_max_frequency_squared
    scale = np.cbrt(tree.tet_rest_volume)[:, None, None]
    key = np.concatenate([np.round(tree.tet_Dm_inv * scale, 10).reshape(len(scale), -1),
                          np.round(C.reshape(len(C), -1) / np.abs(C).max(), 12),
                          np.round(density / density.max(), 12)[:, None],
                          tree.tet_level[:, None]], axis=1)   # level: the volume scale
    _, first, inverse = np.unique(key, axis=0, return_index=True, return_inverse=True)
    omega2 = frequency_squared(tree.tet_Dm_inv[first], tree.tet_rest_volume[first], C[first], density[first])
    omega = np.sqrt(omega2)[inverse.reshape(-1)]
    tau, _ = _relaxation_time(C, D)
    elastic = 2.0 / omega
    return _per_level(tree, elastic * _viscous_factor(0.5 * omega * tau)), _per_level(tree, elastic)


# A run of more steps is a mistake, not a simulation: 1e8 steps at 0.1 ms each are 3 hours.
MAX_STEPS = 10 ** 8
# Rough wall time per step on a 2-core CPU, Taichi on ti.cpu (bench/run.py measures the real ones):
# a fixed cost, plus this much per active element; for the up-front estimate only.
STEP_OVERHEAD_S = 30e-6
ELEMENT_STEP_S = {"linear": 0.12e-6, "quadratic": 0.45e-6}


@dataclass(frozen=True)
class RunCost:
    """What a run of ``simulated`` seconds costs at its coarsest and at its finest (s, steps):
    the start level all the way (a run that never refines) and the finest allowed level all the
    way (a run that refines everything). Wall times are estimates from ELEMENT_STEP_S."""
    simulated: float
    steps_low: int
    steps_high: int
    wall_low: float
    wall_high: float

    def describe(self):
        steps = f"{self.steps_low:,}" if self.steps_low == self.steps_high else f"{self.steps_low:,} to {self.steps_high:,}"
        wall = (_duration(self.wall_low) if self.wall_low == self.wall_high
                else f"{_duration(self.wall_low)} to {_duration(self.wall_high)}")
        return f"{self.simulated:.4g} s simulated in {steps} steps, about {wall} wall on a 2-core CPU"


def _duration(seconds):
    if seconds < 120:
        return f"{seconds:.2g} s"
    return f"{seconds / 60:.3g} min" if seconds < 7200 else f"{seconds / 3600:.3g} h"


def run_cost(frames, frame_time, dt_low_level, dt_high_level, elements_low, elements_high, element):
    """RunCost of ``frames`` frames of ``frame_time`` s at dt_low_level s with elements_low active
    elements (the coarse bound) and at dt_high_level with elements_high (the fine bound). Each
    frame takes equal_steps' whole number of steps, at least one."""
    per_element = ELEMENT_STEP_S[element]
    simulated = frames * frame_time
    steps_low, steps_high = (frames * equal_steps(frame_time, dt)[0] for dt in (dt_low_level, dt_high_level))
    return RunCost(simulated, steps_low, steps_high, steps_low * (STEP_OVERHEAD_S + per_element * elements_low),
                   steps_high * (STEP_OVERHEAD_S + per_element * elements_high))


def equal_steps(duration, dt_limit):
    """(count, dt): the fewest equal steps no longer than dt_limit (s) that make up ``duration``.

    Equal, rather than full steps of dt_limit and a short last one: a short step at the end of
    every frame modulates dt with the frame's period, and that periodic modulation pumps energy
    into the highest modes (a parametric instability of symplectic Euler; tests/test_robustness.py
    holds the undamped energy in a band). Multi-rate runs pass a cycle's length and limit: a
    frame is whole cycles of equal length. (1 - 1e-12): a duration that is a whole number of
    dt_limit, but for round-off, takes that number of steps.
    """
    count = max(1, math.ceil(duration / dt_limit * (1 - 1e-12)))
    return count, duration / count
