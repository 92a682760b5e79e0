"""Turn the mission's LinkConfig into a LinkShaper: the one place that reads the config."""

from __future__ import annotations

from uwmap.common.errors import MissionError
from uwmap.link_shaper.channel import Channel, DelayFn
from uwmap.link_shaper.impairments import LossSpec, Outage, channel_seed, propagation_delay_s
from uwmap.link_shaper.shaper import LinkShaper
from uwmap.link_shaper.tdma import TdmaSchedule
from uwmap.link_shaper.topology import ChannelKey, Topology, channel_label
from uwmap.mission.model import LinkConfig


def outages_by_channel(
    link: LinkConfig, topology: Topology
) -> dict[ChannelKey, tuple[Outage, ...]]:
    """Each channel's scheduled outages; an outage names a channel by its two robots."""
    found: dict[ChannelKey, list[Outage]] = {key: [] for key in topology.channels}
    for config in link.outages:
        outage = Outage(config.start_s, config.end_s)
        if config.robots is None:
            for outages in found.values():
                outages.append(outage)
            continue
        key = tuple(sorted(config.robots))
        if key not in found:
            names = ", ".join(channel_label(k, topology.kind) for k in topology.channels)
            raise MissionError(
                f"link.outages robots {config.robots} is not a channel of the "
                f"{topology.kind} topology (channels: {names})"
            )
        found[key].append(outage)
    return {key: tuple(outages) for key, outages in found.items()}


def shaper_from_link_config(
    link: LinkConfig, robot_ids: list[int], step_s: float, *, unlimited: bool | None = None
) -> LinkShaper:
    """A LinkShaper for ``robot_ids`` under ``link``; ``unlimited`` overrides the config."""
    topology = Topology(kind=link.topology, robots=tuple(robot_ids), hub=link.hub_robot)
    unlimited = link.unlimited if unlimited is None else unlimited
    loss = LossSpec(**link.loss.model_dump())
    outages = outages_by_channel(link, topology)
    positions: dict[int, tuple[float, float]] = {}
    delay: DelayFn | None = None
    if link.propagation_delay:

        def delay(sender: int, receiver: int) -> float:
            return propagation_delay_s(
                positions.get(sender),
                positions.get(receiver),
                metres_per_px=link.metres_per_px,
                sound_speed_m_per_s=link.sound_speed_m_per_s,
            )

    def schedule(key: ChannelKey) -> TdmaSchedule | None:
        if link.mac != "tdma":
            return None
        return TdmaSchedule(
            robots=key, rate_bps=link.rate_bps, slot_s=link.slot_s, guard_s=link.tdma_guard_s
        )

    channels = {
        key: Channel(
            robots=key,
            rate_bps=link.rate_bps,
            frame_bytes=link.frame_bytes,
            frame_overhead_bytes=link.frame_overhead_bytes,
            queue_limit_bytes=link.queue_limit_bytes,
            duplex=link.duplex,
            drop_policy=link.drop_policy,
            unlimited=unlimited,
            loss=loss.build(channel_seed(link.seed, key)),
            outages=outages[key],
            delay=delay,
            schedule=schedule(key),
        )
        for key in topology.channels
    }
    return LinkShaper(
        topology=topology,
        channels=channels,
        frame_bytes=link.frame_bytes,
        rate_bps=link.rate_bps,
        step_s=step_s,
        unlimited=unlimited,
        positions=positions,
    )
