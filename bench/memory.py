"""What an agent's memory holds as its mission grows: the soak's mission run in this one
process (``launch.in_process``), every agent with what its process keeps beside it (the
estimate history, and with ``--viewer`` its live map logged to a Rerun file as ``uwmap run``
does).

    OPENBLAS_NUM_THREADS=1 .venv/bin/python bench/memory.py --robots 16 --steps 300 \
        --json bench/results/memory.json

Every ``--every`` steps it samples the process's resident and anonymous memory
(/proc/self/smaps_rollup), and per agent the Python-side bytes of each part of its state
(a walk of the objects: numpy arrays by their buffers, bytes by their length, containers
and objects by ``sys.getsizeof``; what two parts share is counted with the first). At the
end it frees the parts one after another over all agents (garbage collection and
``malloc_trim`` after each) and reports the resident memory each gave back: this counts
what the walk cannot see, the C++ of gtsam (iSAM2 and its factor graph) and of Rerun. The
per-agent figures are the team's divided by the team size; the imports are measured first,
alone. ``--tracemalloc`` adds the lines of code that allocated the most of what is still
held at the end (slow).
"""

from __future__ import annotations

import os

for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")  # before numpy is imported: one core, as in a run

import argparse  # noqa: E402
import ctypes  # noqa: E402
import gc  # noqa: E402
import re  # noqa: E402
import sys  # noqa: E402
import tempfile  # noqa: E402
import time  # noqa: E402
import tracemalloc  # noqa: E402
from collections import deque  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402
from figures import emit  # noqa: E402
from soak import soak_mission  # noqa: E402

from uwmap.robot_agent.process import release_free_memory  # noqa: E402

MB = 1 << 20


def _smaps() -> dict[str, float]:
    """Rss and Anonymous of this process, MB."""
    text = Path("/proc/self/smaps_rollup").read_text()
    values = dict(re.findall(r"^(Rss|Anonymous|Pss_Anon):\s+(\d+) kB", text, re.M))
    return {k.lower(): int(v) / 1024 for k, v in values.items()}


class _MallInfo2(ctypes.Structure):
    _fields_ = [(name, ctypes.c_size_t) for name in (
        "arena", "ordblks", "smblks", "hblks", "hblkhd", "usmblks", "fsmblks", "uordblks",
        "fordblks", "keepcost")]  # fmt: skip


def _malloc_in_use_mb() -> float | None:
    """Bytes malloc has handed out and not had back (glibc's mallinfo2), MB: what C and
    C++ hold (gtsam, numpy's buffers, Rust's), whatever the heap's fragmentation."""
    try:
        mallinfo2 = ctypes.CDLL("libc.so.6").mallinfo2
    except (OSError, AttributeError):
        return None
    mallinfo2.restype = _MallInfo2
    info = mallinfo2()
    return (info.uordblks + info.hblkhd) / MB


def _trim() -> float:
    """Collect, give freed heap back to the OS, and the resident MB after."""
    gc.collect()
    release_free_memory()
    return _smaps()["rss"]


def deep_bytes(obj: object, seen: set[int]) -> int:
    """The bytes ``obj`` holds that ``seen`` does not yet (which it then does): numpy
    buffers, bytes, containers, objects' attributes; callables, modules and types are not
    followed (a closure would lead back to its owner)."""
    total = 0
    stack = [obj]
    while stack:
        item = stack.pop()
        if id(item) in seen:
            continue
        seen.add(id(item))
        if isinstance(item, np.ndarray):
            total += sys.getsizeof(item)  # with its buffer if it owns one
            if item.base is not None:  # a view: the buffer is its base's
                stack.append(item.base)
            continue
        if callable(item) or isinstance(item, type | type(sys)):
            continue
        total += sys.getsizeof(item)
        if isinstance(item, str | bytes | bytearray | int | float | complex | bool | memoryview):
            continue
        if isinstance(item, dict):
            stack.extend(item.keys())
            stack.extend(item.values())
        elif isinstance(item, list | tuple | set | frozenset | deque):
            stack.extend(item)
        else:
            attrs = getattr(item, "__dict__", None)
            if attrs is not None:
                stack.append(attrs)
            for cls in type(item).__mro__:
                for name in getattr(cls, "__slots__", ()):
                    if hasattr(item, name):
                        stack.append(getattr(item, name))
    return total


def agent_parts(agent, history, view) -> dict[str, object]:
    """The parts of one agent and what its process keeps beside it, by name: the
    containers that reach the others (the exchange view reaches the graph and the
    frames, the state everything) last, so that they count only what is theirs alone."""
    s = agent.state
    frames = s.frontend.frames
    held = frames._held  # as held: arrays, or the older frames' PNG bytes
    return {
        "frames_own": [v for r, v in held.items() if r.robot == s.robot],
        "frames_received": [v for r, v in held.items() if r.robot != s.robot],
        "frames_index": frames,  # the dict itself (its keys), frames counted above
        "prepared_cache": s.frontend._prepared,
        "image_messages": agent.exchange_view._messages,
        "graph_edges": (s.graph.accepted, s.graph.pending, s.graph.rejected),
        "graph_marginals": s.graph._marginals,
        "graph_initial": s.graph._initial,
        "graph_estimates": s.graph._estimate,
        "graph": s.graph,
        "found_similarities": s.found,
        "backbone": s.backbone,
        "outbox": s.outbox,
        "step_times": s.times,
        "exchange_view": agent.exchange_view,
        "frontend": s.frontend,
        "state_rest": s,
        "agent_rest": agent,
        "estimate_history": history,
        "view": view,
    }


def counts(agent) -> dict[str, int]:
    s = agent.state
    own = sum(1 for r in s.frontend.frames if r.robot == s.robot)
    return {
        "frames_own": own,
        "frames_received": len(s.frontend.frames) - own,
        "prepared": len(s.frontend._prepared),
        "image_messages": len(agent.exchange_view._messages),
        "vertices": len(s.graph._estimate),
        "factors": s.graph._factors.size(),
        "edges_accepted": len(s.graph.accepted),
    }


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--robots", type=int, default=16)
    parser.add_argument("--steps", type=int, default=300)
    parser.add_argument("--draw-frames", type=int, default=1000)
    parser.add_argument("--seed", type=int, default=3)
    parser.add_argument("--speed-factor", type=float, default=0.4)
    parser.add_argument("--every", type=int, default=50, help="steps between samples")
    parser.add_argument("--viewer", action="store_true", help="log each map to a Rerun file")
    parser.add_argument("--tracemalloc", action="store_true")
    parser.add_argument("--json", metavar="OUT", help="also write the figures to this file")
    args = parser.parse_args()

    rss_start = _trim()
    # what an agent process imports (the viewer's rerun only with --viewer)
    from uwmap.launch.in_process import run_team
    from uwmap.mission.loading import load_mission
    from uwmap.robot_agent import process  # noqa: F401
    from uwmap.robot_agent.outputs import EstimateHistory
    from uwmap.robot_agent.view import AgentView
    from uwmap.viewer import NullViewer

    if args.viewer:
        from uwmap.viewer.background import BackgroundViewer
        from uwmap.viewer.rerun_viewer import RerunViewer
    rss_imports = _trim()
    malloc_imports = _malloc_in_use_mb() or 0.0

    with tempfile.TemporaryDirectory(prefix="uwmap-memory-") as tmp:
        path = Path(tmp) / "mission.toml"
        soak_mission(path, args.robots, args.draw_frames, args.seed, args.speed_factor)
        mission = load_mission(str(path), [f"clock.max_steps={args.steps}"])
        n = len(mission.robots)
        if args.tracemalloc:
            tracemalloc.start(1)
        side: dict[int, tuple] = {}
        samples = []
        started = time.perf_counter()

        def on_step(step: int, agents: dict) -> None:
            if not side:
                for robot, agent in agents.items():
                    viewer = NullViewer()
                    if args.viewer:
                        viewer = BackgroundViewer(
                            RerunViewer("memory", process=f"agent_{robot}",
                                        part_paths=[Path(tmp) / f"agent_{robot}.rrd"])
                        )  # fmt: skip
                    side[robot] = (EstimateHistory(agent), AgentView(viewer, agent))
            for agent in agents.values():
                history, view = side[agent.state.robot]
                history.after_step(step)
                view.after_step(step, step * mission.clock.step_s)
            if step % args.every and step != args.steps - 1:
                return
            parts: dict[str, int] = {}
            for agent in agents.values():
                seen: set[int] = set()
                for name, obj in agent_parts(agent, *side[agent.state.robot]).items():
                    parts[name] = parts.get(name, 0) + deep_bytes(obj, seen)
            memory = _smaps()
            malloc_mb = _malloc_in_use_mb()
            row = {
                "step": step,
                "wall_s": round(time.perf_counter() - started, 1),
                "rss_mb": round(memory["rss"], 1),
                "anon_mb": round(memory["anonymous"], 1),
                "rss_per_agent_mb": round((memory["rss"] - rss_imports) / n, 1),
                "malloc_per_agent_mb": None
                if malloc_mb is None
                else round((malloc_mb - malloc_imports) / n, 1),
                "python_per_agent_mb": {k: round(v / n / MB, 2) for k, v in parts.items()},
                "python_per_agent_mb_total": round(sum(parts.values()) / n / MB, 1),
                "robot_1": counts(agents[min(agents)]),
            }
            if args.tracemalloc:
                row["traced_mb"] = round(tracemalloc.get_traced_memory()[0] / MB, 1)
            samples.append(row)
            print(
                f"step {step}: rss {row['rss_mb']} MB, {row['rss_per_agent_mb']} MB an agent "
                f"beyond the imports, of which Python {row['python_per_agent_mb_total']}",
                file=sys.stderr,
            )

        run = run_team(mission, on_step=on_step)
        top = []
        if args.tracemalloc:
            snapshot = tracemalloc.take_snapshot()
            tracemalloc.stop()
            for stat in snapshot.statistics("lineno")[:20]:
                frame = stat.traceback[0]
                top.append(
                    {"where": f"{Path(frame.filename).name}:{frame.lineno}",
                     "mb_per_agent": round(stat.size / n / MB, 2), "blocks": stat.count}
                )  # fmt: skip

        # free the parts one by one: what each gives back, over the whole team
        agents = run.agents
        freed: dict[str, float] = {}
        freed_malloc: dict[str, float] = {}
        last = (_trim(), _malloc_in_use_mb() or 0.0)

        def free(name: str, drop) -> None:
            nonlocal last
            for agent in agents.values():
                drop(agent)
            now = (_trim(), _malloc_in_use_mb() or 0.0)
            freed[name] = round((last[0] - now[0]) / n, 2)
            freed_malloc[name] = round((last[1] - now[1]) / n, 2)
            last = now

        def close_view(agent) -> None:
            history, view = side.pop(agent.state.robot)
            view.viewer.close()

        free("viewer_and_history", close_view)
        free("prepared_cache", lambda a: a.state.frontend._prepared.clear())
        free("image_messages", lambda a: a.exchange_view._messages.clear())
        free("frames", lambda a: a.state.frontend.frames.clear())
        free("outbox", lambda a: setattr(a.state, "outbox", None))

        def drop_gtsam(agent) -> None:
            graph = agent.state.graph
            graph._isam = None
            graph._factors = None
            graph._estimate._source = None  # its read functions hold the iSAM2

        free("gtsam_isam2_and_factors", drop_gtsam)
        free("graph_python", lambda a: setattr(a.state, "graph", None))
        free("agent_rest", lambda a: setattr(a, "state", None))
        agents.clear()
        del run
        free_all = _trim()

    figures = {
        "robots": n,
        "steps": args.steps,
        "viewer": args.viewer,
        "rss_mb_start": round(rss_start, 1),
        "rss_mb_after_imports": round(rss_imports, 1),
        "samples": samples,
        "freed_per_agent_mb": freed,  # resident memory given back
        "freed_malloc_per_agent_mb": freed_malloc,  # malloc's bytes in use given back
        "rss_mb_after_freeing_all": round(free_all, 1),
        "tracemalloc_top": top,
    }
    emit(figures, Path(args.json) if args.json else None)
    return 0


if __name__ == "__main__":
    sys.exit(main())
