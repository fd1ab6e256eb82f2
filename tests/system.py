"""What some tests need of the machine (a Vulkan driver, Xvfb): without it they skip, except
under CI (``$CI`` set; .ci/run installs both), where a missing piece fails the test."""
import os
import shutil

import pytest

IN_CI = bool(os.environ.get("CI"))


def require(found, description):
    """Skip (or, under CI, fail) unless ``found``; ``description`` says what is missing."""
    if not found:
        if IN_CI:
            pytest.fail(f"CI is set, so this must run, but: {description}")
        pytest.skip(description)


def require_vulkan():
    from sim.render.ggui import vulkan_driver_present
    require(*vulkan_driver_present())


def require_xvfb():
    require(shutil.which("xvfb-run") is not None, "xvfb-run is not installed (apt-get install xvfb xauth)")
