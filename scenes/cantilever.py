"""Cantilever: a soft box fixed to a wall at x = 0 and bent by gravity (the paper's Fig. 2)."""

from sim.materials import isotropic
from sim.scene import Box, Levels, Render, Scene, Simulation

LENGTH, HEIGHT = 1.0, 0.25        # m; the beam is LENGTH x HEIGHT x HEIGHT

SCENE = Scene(
    name="cantilever",
    description="box fixed to a wall and bent by gravity (paper Fig. 2)",
    geometry=Box(cells=(8, 2, 2), size=(LENGTH, HEIGHT, HEIGHT)),
    # Rubber-like: soft enough to bend visibly under its own weight.
    material=isotropic(E=2.0e6, nu=0.3, density=1000.0, shear_viscosity=20.0),
    simulation=Simulation(
        frames=90,
        fixed=lambda X: X[:, 0] <= 1e-9,          # the wall at x = 0 holds the left face
        ground_height=-0.6,                       # a floor far below, for the picture
    ),
    levels=Levels(count=3, linear_tol=0.05),
    render=Render(camera_position=(1.1, 0.75, 1.55), camera_lookat=(0.5, 0.0, 0.125), wall_x=0.0),
    probes={"tip": lambda X: X[:, 0] >= LENGTH - 1e-9},   # the free end face
)

if __name__ == "__main__":
    import sys

    from main import main
    sys.exit(main([__file__] + sys.argv[1:]))
