"""The mission: what a run is made of, in one place.

- ``model``: the pydantic model (scene, camera, link, strategy, clock, output, robots);
- ``loading``: mission files (TOML), ``--set`` overrides and one-line errors;
- ``patterns`` and ``paths``: the robots' pre-programmed paths the mission describes,
  resampled at their speed (the source flies them; an agent learns its own start there);
- ``path_stats``: the paths' statistics and overlaps, comparable with the seed paper's;
- ``files/``: the shipped missions (``paper.toml``: the seed paper's reference values);
- ``cmd_mission``: ``uwmap mission show``.

Everything here is pure: every process imports it, none of it talks to Zenoh.
"""

from uwmap.mission.loading import load_mission, mission_to_toml, validate_mission
from uwmap.mission.model import Mission

__all__ = ["Mission", "load_mission", "mission_to_toml", "validate_mission"]
