"""Command-line programs over :mod:`lpv_reduction_ros.core` (entry points ``lpv-*`` in setup.py).

Every tool has ``main(args=None) -> int`` and runs through :func:`.cli_common.run_cli`, so a bad
option, a malformed file or a numerical failure ends with exit code 2 and a one-line
``error: ...`` message on stderr, never a traceback.
"""
