"""Whether ``example-robot-data`` (the ``[robots]`` extra) is installed: the skip mark of the robot tests."""

from __future__ import annotations

import importlib.metadata

import pytest

__all__ = ["HAVE_ROBOTS", "needs_robots"]

try:
    importlib.metadata.distribution("example-robot-data")
    HAVE_ROBOTS = True
except importlib.metadata.PackageNotFoundError:
    HAVE_ROBOTS = False

needs_robots = pytest.mark.skipif(not HAVE_ROBOTS, reason="example-robot-data (the [robots] extra) "
                                  "is not installed")
