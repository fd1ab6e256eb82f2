"""Rubber ball: a voxelized sphere dropped on the ground, squashing and bouncing (the paper's opening example)."""

from sim.materials import isotropic
from sim.scene import Levels, Render, Scene, Simulation, Sphere

RADIUS = 0.2      # m
DROP_HEIGHT = 0.2  # m, of the ball's lowest point above the ground
DROP_SPEED = 1.0   # m/s, thrown down: it lands in the fourth frame at 2.2 m/s (as if dropped from 0.25 m)

SCENE = Scene(
    name="rubber_ball",
    description="voxelized rubber sphere dropped on the ground (paper section 1)",
    geometry=Sphere(radius=RADIUS, center=(0.0, RADIUS + DROP_HEIGHT, 0.0), pitch=0.08),
    material=isotropic(E=3.0e5, nu=0.4, density=1100.0, shear_viscosity=4.0, name="rubber"),
    simulation=Simulation(frames=60, ground_height=0.0, ground_friction=0.3, initial_velocity=(0.0, -DROP_SPEED, 0.0)),
    levels=Levels(count=3),
    render=Render(camera_position=(0.0, 0.45, 1.4), camera_lookat=(0.0, 0.22, 0.0)),
    probes={"bottom": lambda X: X[:, 1] <= X[:, 1].min() + 1e-9},
)

if __name__ == "__main__":
    import sys

    from main import main
    sys.exit(main([__file__] + sys.argv[1:]))
