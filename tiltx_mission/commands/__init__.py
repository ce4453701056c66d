"""One module per CLI command; each defines ``register(subparsers)``. See :mod:`tiltx_mission.cli`."""
