"""Anisotropic block: an orthotropic block, stiff along its fibres (x), bent by gravity (paper Fig. 3a)."""

from sim.materials import orthotropic
from sim.scene import Box, Levels, Render, Scene, Simulation

# Fibres along x: ten times stiffer along the beam than across it.
FIBRE = orthotropic(Ex=4.0e6, Ey=4.0e5, Ez=4.0e5, nu_xy=0.3, nu_yz=0.3, nu_xz=0.3,
                    G_yz=1.5e5, G_xz=4.0e5, G_xy=4.0e5, density=1000.0, damping_time=5e-5,
                    name="fibres along x")

SCENE = Scene(
    name="anisotropic_block",
    description="orthotropic block, fibres along the beam (paper Fig. 3a)",
    geometry=Box(cells=(6, 2, 2), size=(0.75, 0.25, 0.25)),
    material=FIBRE,
    simulation=Simulation(frames=60, fixed=lambda X: X[:, 0] <= 1e-9),
    levels=Levels(count=3),
    render=Render(camera_position=(0.95, 0.6, 1.45), camera_lookat=(0.42, 0.04, 0.125), wall_x=0.0),
    probes={"tip": lambda X: X[:, 0] >= 0.75 - 1e-9},
)

if __name__ == "__main__":
    import sys

    from main import main
    sys.exit(main([__file__] + sys.argv[1:]))
