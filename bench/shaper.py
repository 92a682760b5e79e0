"""Benchmark the link shaper through the real process over loopback Zenoh.

    python bench/shaper.py --json OUT

Three runs against a spawned ``uwmap shaper``, the bench acting as the mission clock and
four lockstep agents:
- throughput: ``link.unlimited = true`` (every message is delivered at the next tick, all
  bytes accounted), batches of envelopes per step; messages per wall second, median of rounds;
- overhead: one message per step; wall time from the tick's publication to the delivery
  on ``modem/<dst>/rx`` (median);
- saturation: the default 4800 bit/s half-duplex mesh with every channel overloaded;
  bytes sent per channel per step against capacity, from ``modem/stats``.
"""

from __future__ import annotations

import argparse
import signal
import socket
import statistics
import subprocess
import sys
import threading
import time
from pathlib import Path

import zenoh
from figures import emit

from uwmap.common.connection import ConnectionOptions
from uwmap.common.keys import MissionKeys
from uwmap.common.session import open_session
from uwmap.common.wire import PRIORITY_BULK, BacklogReport, ClockTick, DoneReport, Envelope
from uwmap.link_shaper.stats_wire import StatsReport

ROBOTS = (1, 2, 3, 4)


class Rig:
    """A shaper process and the bench's session playing clock and agents."""

    def __init__(self, *overrides: str) -> None:
        with socket.socket() as sock:
            sock.bind(("127.0.0.1", 0))
            port = sock.getsockname()[1]
        endpoint = f"tcp/127.0.0.1:{port}"
        self.keys = MissionKeys(f"bench{port}")
        args = ["--set", f"name=bench{port}", "--set", "clock.done_timeout_s=30"]
        for override in overrides:
            args += ["--set", override]
        self.proc = subprocess.Popen(
            [
                sys.executable,
                "-m",
                "uwmap.cli",
                "shaper",
                *args,
                "--listen",
                endpoint,
                "--no-multicast-scouting",
            ],
        )
        self.session = open_session(
            ConnectionOptions(connect=(endpoint,), multicast_scouting=False)
        )
        self.cond = threading.Condition()
        self.rx_count = 0
        self.rx_times: list[float] = []
        self.backlogs: set[tuple[int, int]] = set()
        self.stats: list[StatsReport] = []
        self.subs = [
            self.session.declare_subscriber(self.keys.modem_rx("*"), self._on_rx),
            self.session.declare_subscriber(self.keys.modem_backlog("*"), self._on_backlog),
            self.session.declare_subscriber(self.keys.modem_stats, self._on_stats),
        ]
        deadline = time.monotonic() + 30
        while not any(
            r.ok is not None
            for r in self.session.liveliness().get(self.keys.alive("shaper"), timeout=0.5)
        ):
            if time.monotonic() > deadline:
                raise RuntimeError("the shaper did not come up")
        block = zenoh.CongestionControl.BLOCK
        self.tx = {
            r: self.session.declare_publisher(self.keys.modem_tx(r), congestion_control=block)
            for r in ROBOTS
        }
        self.sent = dict.fromkeys(ROBOTS, 0)
        self.step = -1

    def _on_rx(self, sample: zenoh.Sample) -> None:
        now = time.perf_counter()
        with self.cond:
            self.rx_count += 1
            self.rx_times.append(now)
            self.cond.notify_all()

    def _on_backlog(self, sample: zenoh.Sample) -> None:
        report = BacklogReport.decode(sample.payload.to_bytes())
        with self.cond:
            self.backlogs.add((report.robot, report.step))
            self.cond.notify_all()

    def _on_stats(self, sample: zenoh.Sample) -> None:
        with self.cond:
            self.stats.append(StatsReport.decode(sample.payload.to_bytes()))

    def send(self, src: int, dst: int, size: int) -> None:
        self.tx[src].put(Envelope(src, dst, self.sent[src], PRIORITY_BULK, bytes(size)).encode())
        self.sent[src] += 1

    def tick(self, expect_rx: int | None = None) -> float:
        """Report the step done, publish the next tick, wait for its backlog reports (and
        for ``expect_rx`` deliveries in all); returns the wall time the tick went out."""
        if self.step >= 0:
            for r in ROBOTS:
                self.session.put(
                    self.keys.agent_done(r), DoneReport(r, self.step, self.sent[r]).encode()
                )
        self.step += 1
        sent_at = time.perf_counter()
        self.session.put(self.keys.clock, ClockTick(self.step, float(self.step)).encode())
        with self.cond:
            ok = self.cond.wait_for(
                lambda: (
                    all((r, self.step) in self.backlogs for r in ROBOTS)
                    and (expect_rx is None or self.rx_count >= expect_rx)
                ),
                timeout=60,
            )
        if not ok:
            raise RuntimeError(f"step {self.step} did not complete")
        return sent_at

    def close(self) -> None:
        for sub in self.subs:
            sub.undeclare()
        self.session.close()
        self.proc.send_signal(signal.SIGINT)
        self.proc.wait(timeout=30)


def throughput(rig: Rig, per_step: int, steps: int) -> float:
    """Messages per wall second through the process (sent in, delivered out)."""
    rig.tick()
    pairs = [(s, d) for s in ROBOTS for d in ROBOTS if s != d]
    start = time.perf_counter()
    total = rig.rx_count
    for _ in range(steps):
        for i in range(per_step):
            rig.send(*pairs[i % len(pairs)], 100)
        total += per_step
        rig.tick(expect_rx=total)
    return steps * per_step / (time.perf_counter() - start)


def overhead_ms(rig: Rig, steps: int) -> list[float]:
    """Tick publication to delivery, one message per step."""
    rig.tick()
    samples = []
    for _ in range(steps):
        rig.send(1, 2, 92)
        expected = rig.rx_count + 1
        sent_at = rig.tick(expect_rx=expected)
        samples.append((rig.rx_times[expected - 1] - sent_at) * 1000.0)
    return samples


def saturation(rig: Rig, steps: int) -> tuple[float, int, float]:
    """(utilisation, max bytes on a channel in a step, capacity) with every channel
    overloaded: each robot offers each peer 1000 B per step."""
    for _ in range(steps + 1):
        for src in ROBOTS:
            for dst in ROBOTS:
                if src != dst:
                    rig.send(src, dst, 1000)
        rig.tick()
    rows = [
        row
        for report in rig.stats
        if report.step >= 1
        for row in report.channels
        if row.channel != "unrouted"
    ]
    utilisation = sum(r.sent_bytes for r in rows) / sum(r.capacity_bytes for r in rows)
    return utilisation, max(r.sent_bytes for r in rows), max(r.capacity_bytes for r in rows)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--json", type=Path, metavar="OUT", help="write the figures here")
    parser.add_argument("--rounds", type=int, default=5)
    parser.add_argument("--per-step", type=int, default=2000, help="throughput batch")
    args = parser.parse_args()

    rig = Rig("link.unlimited=true")
    try:
        rates = [throughput(rig, args.per_step, 10) for _ in range(args.rounds)]
        latencies = overhead_ms(rig, 200)
    finally:
        rig.close()
    rig = Rig()  # the default link: 4800 bit/s half-duplex mesh, 1 s steps
    try:
        utilisation, max_bytes, capacity = saturation(rig, 60)
    finally:
        rig.close()
    figures = {
        "msgs_per_s": round(statistics.median(rates), 1),
        "p50_overhead_ms": round(statistics.median(latencies), 3),
        "utilisation_at_saturation": round(utilisation, 4),
        "max_bytes_per_channel_step": max_bytes,
        "capacity_bytes_per_channel_step": capacity,
    }
    print(
        f"msgs/s: link.unlimited = true, {args.per_step} envelopes of 100 B per lockstep "
        f"step, median of {args.rounds} rounds of 10 steps: {sorted(round(r) for r in rates)}"
    )
    print(
        "overhead: tick published -> envelope on modem/<dst>/rx, 1 message per step, "
        f"200 steps; p90 {statistics.quantiles(latencies, n=10)[-1]:.3f} ms"
    )
    print(
        "saturation: 4800 bit/s half-duplex mesh, every robot offers each peer 1000 B "
        "per step, 60 steps"
    )
    emit(figures, args.json)
    return 0


if __name__ == "__main__":
    sys.exit(main())
