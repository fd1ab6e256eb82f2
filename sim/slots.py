"""The slots of a body's three small arrays, read and written by name.

``counts`` (ints): the active set's counts, rebuilt with it; the last switching pass's
tallies; the body's fixed counts (colliders, samples, moved vertices, pressures) and the
finest level switching may reach. ``parameters`` (floats): the scene values the step and
the passes read. ``reductions`` (floats): sums a launch leaves for the host or a later loop.
They are arrays, not scalar arguments, because a kernel takes at most 64 arguments.
"""
from enum import IntEnum


class Count(IntEnum):
    ACTIVE = 0          # active tets
    NEEDED = 1          # vertices whose positions are maintained: used or hanging
    FREE = 2            # degrees of freedom that move: used, not hanging, not fixed
    FINEST_LEVEL = 3    # finest level with an active tet
    COARSEST_LEVEL = 4  # coarsest level with an active tet
    REFINED = 5         # tets the last switching pass marked to refine
    COARSENED = 6       # families it marked to coarsen
    COLLIDERS = 7       # colliders (sim.contact)
    PATH_MOVING = 8     # 1: the colliders' paths have a row per step of a launch
    HELD = 9            # 1: some displacement components are held
    SAMPLES = 10        # embedded-surface samples that touch colliders
    PRESCRIBED = 11     # vertices moved along prescribed paths
    PRESSURES = 12      # surface pressures
    MAX_LEVEL = 13      # the finest level switching may reach


ACTIVE_SET_COUNTS = 5   # the first slots, which a rebuild writes and returns


class Parameter(IntEnum):
    GRAVITY_X = 0       # m/s^2
    GRAVITY_Y = 1
    GRAVITY_Z = 2
    DAMPING = 3         # mass-proportional velocity damping, 1/s
    RECOVERY_TOL = 4    # the switching options (sim.switching.SwitchingOptions); 0: no recovery indicator
    RECOVERY_FLOOR = 5
    HYSTERESIS = 6
    COARSEN_TOL = 7


class Sum(IntEnum):
    ENERGY = 0          # sum V e.C e over the active tets (the recovery indicator's scale)
    STIFFNESS = 1       # sum V lambda_max(C)
    STRAIN_SCALE = 2    # the energy RMS strain, sqrt(ENERGY / STIFFNESS)
    RESIDUAL = 3        # a static solve's step: sum |residual force|^2 over the free vertices
    ACTING = 4          # sum |forces acting|^2
    KINETIC = 5         # kinetic energy after the step, J
    PREVIOUS_KINETIC = 6
