"""Stiff/soft block: the half near the wall is 20 times stiffer than the free half (paper Fig. 4)."""

from sim.materials import isotropic
from sim.scene import Box, Levels, Render, Scene, Simulation, regions

SOFT = isotropic(E=5.0e5, nu=0.3, density=1000.0, shear_viscosity=5.0, name="soft")
STIFF = isotropic(E=1.0e7, nu=0.3, density=1000.0, shear_viscosity=100.0, name="stiff")
LENGTH = 1.0
# Just past the middle, off the level-0 and level-1 grid planes: the coarse tets there hold
# both materials, so their constants and level selection conditions are homogenized from them.
INTERFACE_X = 0.515 * LENGTH

SCENE = Scene(
    name="stiff_soft_block",
    description="block whose half near the wall is 20x stiffer (paper Fig. 4)",
    geometry=Box(cells=(8, 2, 2), size=(LENGTH, 0.25, 0.25)),
    # region(centroids) -> index into the materials: 1 (stiff) for x < INTERFACE_X
    material=regions([SOFT, STIFF], lambda X: (X[:, 0] < INTERFACE_X).astype(int)),
    simulation=Simulation(frames=60, fixed=lambda X: X[:, 0] <= 1e-9),
    levels=Levels(count=3),
    render=Render(camera_position=(1.15, 0.7, 1.75), camera_lookat=(0.52, 0.0, 0.125), wall_x=0.0,
                  color_by="material"),
    probes={"tip": lambda X: X[:, 0] >= LENGTH - 1e-9},
)

if __name__ == "__main__":
    import sys

    from main import main
    sys.exit(main([__file__] + sys.argv[1:]))
