"""The error of a scene value that cannot be simulated: a leaf module, so that the scene
description (sim.scene) and the parts it is made of (sim.colliders) both raise it."""


class SceneError(ValueError):
    """A scene value that cannot be simulated; the message names the field."""
