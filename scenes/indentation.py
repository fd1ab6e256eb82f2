"""Indentation: a rigid sphere pressed slowly into a thick soft block, held, then released."""
import math


from sim.materials import isotropic
from sim.scene import Box, Levels, Render, Scene, Simulation, SphereCollider

WIDTH, DEPTH = 1.0, 0.5    # m: the block is WIDTH x DEPTH x WIDTH, its top face at y = 0
RADIUS = 0.15              # m, of the sphere
INDENT = 0.06              # m, deepest approach below the top face
PRESS, HOLD, RELEASE = 0.8, 0.4, 0.6   # s


def sphere_centre(t):
    """Down over PRESS s, still for HOLD s, back up over RELEASE s (smooth at both ends)."""
    if t < PRESS:
        depth = INDENT * 0.5 * (1 - math.cos(math.pi * t / PRESS))
    elif t < PRESS + HOLD:
        depth = INDENT
    else:
        depth = INDENT * 0.5 * (1 + math.cos(math.pi * min(1.0, (t - PRESS - HOLD) / RELEASE)))
    return (0.0, RADIUS - depth + 0.005, 0.0)   # starts 5 mm above the top face


SCENE = Scene(
    name="indentation",
    description="rigid sphere pressed into a soft block and released: refinement under the contact only",
    geometry=Box(cells=(4, 2, 4), size=(WIDTH, DEPTH, WIDTH), origin=(-WIDTH / 2, -DEPTH, -WIDTH / 2)),
    material=isotropic(E=1.0e5, nu=0.3, density=300.0, shear_viscosity=20.0, name="foam"),   # damped, as foam is
    # Glued to a base. Without gravity: let go unloaded, the block would settle under its weight in a
    # wave that strains (and refines) all of it, where this scene is about the contact's strain alone.
    simulation=Simulation(frames=75, gravity=(0.0, 0.0, 0.0), fixed=lambda X: X[:, 1] <= -DEPTH + 1e-9),
    colliders=(SphereCollider(name="tool", radius=RADIUS, motion=sphere_centre, mu=0.0),),
    levels=Levels(count=3),
    render=Render(camera_position=(0.9, 0.75, 1.25), camera_lookat=(0.0, -0.15, 0.0), edges=True),
    probes={"under_tool": lambda X: (X[:, 1] >= -1e-9) & (X[:, 0] ** 2 + X[:, 2] ** 2 <= 0.01 + 1e-9)},
)

if __name__ == "__main__":
    import sys

    from main import main
    sys.exit(main([__file__] + sys.argv[1:]))
