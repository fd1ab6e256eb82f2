"""When each level kicks and when switching passes run: one schedule for the host and the kernels.

Multi-rate stepping (docs/method.md, "Time stepping"): with c the coarsest and f the finest
active level, a cycle is 2^(f - c) steps of the finest level's h; level l kicks (v += h_l
M^-1 f_l, h_l = 2^(f - l) h) at the cycle's steps that are multiples of 2^(f - l), and every
free vertex drifts at every step. Switching passes run at cycle boundaries, where all levels
are in step, once ``interval`` finest steps have gone by since the last.

The functions are plain Python with Taichi's syntax; the ``*_func`` twins are the same bodies
as Taichi functions, so the serial launch and the host follow one rule.
"""
import taichi as ti


def coarsest_kicking(substep, coarsest, finest):
    """The coarsest level that kicks at ``substep`` (finest steps from the cycle's start, from
    0) of a cycle over levels coarsest..finest: every level from it to the finest kicks."""
    level = finest
    rest = substep
    while level > coarsest and rest % 2 == 0:
        rest = rest // 2
        level = level - 1
    return level


def pass_due(substep, pass_wait):
    """Whether a switching pass runs before ``substep`` of a cycle, with ``pass_wait`` finest
    steps left before passes may run again (<= 0: they may)."""
    return substep == 0 and pass_wait <= 0


def full_pass(pass_index, full_every):
    """Whether the ``pass_index``-th pass of a run (from 0) is full: the recovery indicator and
    coarsening too (sim.switching.SwitchingOptions.full_every)."""
    return pass_index % full_every == 0


coarsest_kicking_func = ti.func(coarsest_kicking)
pass_due_func = ti.func(pass_due)
full_pass_func = ti.func(full_pass)


def kick_evaluations(level_counts, coarsest, finest, cycle_levels):
    """(2^cycle_levels,) element evaluations at each step of a cycle: the active tets of the
    levels that kick then. level_counts: active tets per level; cycle_levels: f - c, or 0
    when every level steps at the finest step (global stepping)."""
    total = sum(level_counts)
    if cycle_levels == 0:
        return [total]
    return [sum(level_counts[coarsest_kicking(s, coarsest, finest):]) for s in range(2 ** cycle_levels)]
