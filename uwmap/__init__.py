"""Cooperative underwater photo-mapping under acoustic bandwidth limits.

Every process lives in its own subpackage (``robot_agent``, ``link_shaper``,
``mosaic_source``, ``launch``); the mission they all run is ``mission``, the live view they
log to is ``viewer``, and what else several of them share is in ``common``.
They sit under ``uwmap`` so that ROS 2's top-level ``launch`` package can neither
shadow ours nor be shadowed by it.
"""

from importlib.metadata import PackageNotFoundError, version

try:
    __version__ = version("uwmap")
except PackageNotFoundError:  # running from a source tree that was never installed
    __version__ = "0.0.0+unknown"
