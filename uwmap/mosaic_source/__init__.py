"""The mosaic source: the world the robots fly over, and the mission clock.

Pure parts: ``scene`` (the generated sea floor), ``camera`` (frames as the robots see
them), ``optics`` (lamps, water and marine snow for the camera), ``vehicle`` (the paths as
the vehicles really fly them, with their DVL and compass), ``world`` (all of it for one
step), ``clock`` (pacing, done reports, the start barrier) and ``picture`` (the paths drawn
on the scene). ``scene_cache`` reads and caches scenes on disk; ``process`` and
``cmd_source`` / ``cmd_scene`` add Zenoh and the command line. The paths the robots fly
are the mission's: ``uwmap.mission.paths``.
"""
