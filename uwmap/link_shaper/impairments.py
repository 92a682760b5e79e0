"""Seeded, reproducible impairments: fragment loss, scheduled outages, propagation delay.

Every channel owns its own random stream (seeded from the link seed and the channel),
drawn once per fragment in transmission order, so a run's losses do not depend on how
Zenoh interleaved the traffic of different channels.
"""

from __future__ import annotations

import math
import random
from dataclasses import dataclass
from typing import Protocol


class LossModel(Protocol):
    """Decides, fragment by fragment, whether the receiver gets it."""

    def lost(self) -> bool: ...


class NoLoss:
    """A perfect channel."""

    def lost(self) -> bool:
        return False


class BernoulliLoss:
    """Each fragment is lost independently with ``probability``."""

    def __init__(self, *, probability: float, seed: int) -> None:
        if not 0.0 <= probability <= 1.0:
            raise ValueError(f"loss probability must be in [0, 1], got {probability}")
        self.probability = probability
        self._rng = random.Random(seed)

    def lost(self) -> bool:
        return self._rng.random() < self.probability


class GilbertElliottLoss:
    """Bursty loss: a two-state Markov chain (good, bad) with a loss rate per state.

    The state moves once per fragment, before the fragment is judged.
    """

    def __init__(
        self,
        *,
        good_to_bad: float,
        bad_to_good: float,
        loss_good: float,
        loss_bad: float,
        seed: int,
    ) -> None:
        for name, value in [
            ("good_to_bad", good_to_bad),
            ("bad_to_good", bad_to_good),
            ("loss_good", loss_good),
            ("loss_bad", loss_bad),
        ]:
            if not 0.0 <= value <= 1.0:
                raise ValueError(f"{name} must be in [0, 1], got {value}")
        self.good_to_bad = good_to_bad
        self.bad_to_good = bad_to_good
        self.loss_good = loss_good
        self.loss_bad = loss_bad
        self.bad = False
        self._rng = random.Random(seed)

    def lost(self) -> bool:
        flip = self.bad_to_good if self.bad else self.good_to_bad
        if self._rng.random() < flip:
            self.bad = not self.bad
        return self._rng.random() < (self.loss_bad if self.bad else self.loss_good)


@dataclass(frozen=True)
class LossSpec:
    """How to build a channel's loss model; ``model`` is none, bernoulli or gilbert_elliott."""

    model: str = "none"
    probability: float = 0.0
    good_to_bad: float = 0.01
    bad_to_good: float = 0.3
    loss_good: float = 0.0
    loss_bad: float = 0.5

    def build(self, seed: int) -> LossModel:
        if self.model == "none":
            return NoLoss()
        if self.model == "bernoulli":
            return BernoulliLoss(probability=self.probability, seed=seed)
        if self.model == "gilbert_elliott":
            return GilbertElliottLoss(
                good_to_bad=self.good_to_bad,
                bad_to_good=self.bad_to_good,
                loss_good=self.loss_good,
                loss_bad=self.loss_bad,
                seed=seed,
            )
        raise ValueError(f"unknown loss model {self.model!r}")


def channel_seed(link_seed: int, channel_key: tuple[int, ...]) -> int:
    """A stable seed per channel (Python's ``hash`` is salted per process, so not that)."""
    seed = link_seed * 1_000_003
    for robot in channel_key:
        seed = seed * 65_537 + robot
    return seed


@dataclass(frozen=True)
class Outage:
    """The channel carries nothing in ``[start_s, end_s)`` mission seconds."""

    start_s: float
    end_s: float

    def overlaps(self, start_s: float, end_s: float) -> bool:
        """Whether airtime ``[start_s, end_s]`` touches the outage (a zero-length
        transmission counts at its instant)."""
        if end_s <= start_s:
            return self.start_s <= start_s < self.end_s
        return start_s < self.end_s and end_s > self.start_s


def in_outage(outages: tuple[Outage, ...], start_s: float, end_s: float) -> bool:
    """Whether any outage hits a fragment on the air from ``start_s`` to ``end_s``."""
    return any(outage.overlaps(start_s, end_s) for outage in outages)


def propagation_delay_s(
    a_px: tuple[float, float] | None,
    b_px: tuple[float, float] | None,
    *,
    metres_per_px: float,
    sound_speed_m_per_s: float,
) -> float:
    """Acoustic travel time between two positions in scene pixels; 0 if one is unknown."""
    if a_px is None or b_px is None:
        return 0.0
    distance_m = math.hypot(a_px[0] - b_px[0], a_px[1] - b_px[1]) * metres_per_px
    return distance_m / sound_speed_m_per_s
