"""Mesh drop: any watertight surface mesh file (OBJ/STL/PLY/GLB) voxelized and dropped (--mesh FILE)."""

from sim.materials import isotropic
from sim.scene import Levels, MeshFile, Render, Scene, Simulation

# The torus shipped in scenes/assets was made by the project (trimesh.creation.torus);
# pass --mesh path/to/your.obj to drop your own (scale and offset apply to it too).
SCENE = Scene(
    name="mesh_drop",
    description="a surface mesh file voxelized and dropped on the ground (default: a torus)",
    geometry=MeshFile(path="assets/torus.obj", pitch=0.07, scale=1.0, offset=(0.0, 0.4, 0.0)),
    material=isotropic(E=1.0e5, nu=0.35, density=1000.0, shear_viscosity=1.5, name="jelly"),
    simulation=Simulation(frames=45, ground_height=0.0, ground_friction=0.4),
    levels=Levels(count=3),
    render=Render(camera_position=(0.0, 0.75, 1.4), camera_lookat=(0.0, 0.15, 0.0)),
)

if __name__ == "__main__":
    import sys

    from main import main
    sys.exit(main([__file__] + sys.argv[1:]))
