"""Independent references the tests and the benchmark measure the project against (scikit-fem
solutions on the project's meshes). Not part of the simulator, and not installed."""
