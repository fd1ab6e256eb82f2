"""Ball against a wall: the rubber ball thrown at a rigid box bounces off its side, then off the ground."""

from sim.materials import isotropic
from sim.scene import BoxCollider, Levels, Render, Scene, Simulation, Sphere

RADIUS = 0.2            # m, the ball's
WALL_X = 0.4            # m, the x of the box's face the ball hits
HEIGHT = 0.3            # m, of the ball's centre at the start
THROW = (2.0, 1.0, 0.0)  # m/s: it reaches the wall in the fourth frame, rising; lands at 1.7 m/s

SCENE = Scene(
    name="ball_against_wall",
    description="rubber ball thrown at a rigid box: it squashes against the side and bounces back to the ground",
    geometry=Sphere(radius=RADIUS, center=(0.0, HEIGHT, 0.0), pitch=0.08),
    material=isotropic(E=3.0e5, nu=0.4, density=1100.0, shear_viscosity=4.0, name="rubber"),
    simulation=Simulation(frames=22, ground_height=0.0, ground_friction=0.3, initial_velocity=THROW),
    colliders=(BoxCollider(name="wall", half_size=(0.1, 0.35, 0.4), motion=(WALL_X + 0.1, 0.35, 0.0), mu=0.1),),
    levels=Levels(count=3),
    render=Render(camera_position=(-0.5, 0.9, 2.0), camera_lookat=(0.1, 0.25, 0.0)),
    probes={"centre": lambda X: (X[:, 0] ** 2 + (X[:, 1] - HEIGHT) ** 2 + X[:, 2] ** 2) <= (0.75 * RADIUS) ** 2},
)

if __name__ == "__main__":
    import sys

    from main import main
    sys.exit(main([__file__] + sys.argv[1:]))
