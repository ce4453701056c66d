"""Fixtures: defined in hil_rig.py (a module with its own name, so that test files can import its
helpers without colliding with the other folders' conftest modules)."""

from hil_rig import *  # noqa: F403
