"""The whole team in one process (``uwmap.launch.in_process``: the source's world, the
shaper and every agent by their own step code, no transport) over many random short
missions, every strategy, with hypothesis reaching for the edge cases: one-frame robots,
everyone starting at once, a robot starting after the others finished, identical paths,
images of vertices not yet placed, robots that never meet. No agent may die of its mission,
and every frame an agent took is placed in its map."""

from __future__ import annotations

from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from uwmap.common.vertex import VertexRef
from uwmap.launch.in_process import run_team
from uwmap.launch.run import mission_for_strategy
from uwmap.mission.model import Mission
from uwmap.mission.paths import mission_paths
from uwmap.mission.random_mission import random_mission
from uwmap.robot_agent.outputs import write_outputs

SCENE = (1024, 768)  # small: the generated floor is made once and cached
EDGE_CASES = ("none", "one_frame", "all_at_once", "after_the_others", "identical_paths")


def _shaped(mission: Mission, case: str, strategy: str, rate_bps: float, loss: float) -> Mission:
    data = mission.model_dump()
    robots = data["robots"]
    if case == "one_frame":
        robots[0]["path"]["frames"] = 1
    elif case == "all_at_once":
        for robot in robots:
            robot["path"]["start_step"] = 0
    elif case == "after_the_others":
        paths = mission_paths(mission)
        ends = [p.start_step + p.frames for r, p in paths.items() if r != robots[-1]["id"]]
        robots[-1]["path"]["start_step"] = max(ends)
    elif case == "identical_paths":
        robots[1]["path"] = dict(robots[0]["path"])
    data["link"]["rate_bps"] = rate_bps
    if loss:
        data["link"]["loss"] = {"model": "bernoulli", "probability": loss}
    data["clock"]["drain_steps"] = 4
    return mission_for_strategy(Mission.model_validate(data), strategy)


@settings(
    max_examples=50,
    deadline=None,
    derandomize=True,  # the same 50 missions in every CI run
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture],
)
@given(
    seed=st.integers(0, 10_000),
    robots=st.integers(2, 6),
    frames=st.integers(1, 25),
    case=st.sampled_from(EDGE_CASES),
    strategy=st.sampled_from(("none", "multi", "full", "gain")),
    rate_bps=st.sampled_from((300.0, 1200.0, 4800.0)),
    loss=st.sampled_from((0.0, 0.3)),
)
def test_every_random_team_runs_to_its_end_with_every_frame_placed(
    tmp_path_factory, seed, robots, frames, case, strategy, rate_bps, loss
):
    base = random_mission(seed, robots=robots, scene_size_px=SCENE, max_frames=frames)
    mission = _shaped(base, case, strategy, rate_bps, loss)
    run = run_team(mission)  # no agent raises
    for robot, agent in run.agents.items():
        for vertex in run.frames_taken[robot]:
            assert agent.state.graph.has_vertex(VertexRef(robot, vertex)), (robot, vertex)
    out = tmp_path_factory.mktemp("team")
    starts = {r.id: r.path.start_step for r in mission.robots}
    for agent in run.agents.values():
        write_outputs(out, agent, start_steps=starts, step_s=mission.clock.step_s)


def test_sixteen_robots_of_a_few_frames_each():
    mission = _shaped(
        random_mission(99, robots=16, scene_size_px=(2048, 2048), max_frames=3),
        "none",
        "multi",
        4800.0,
        0.0,
    )
    run = run_team(mission)
    assert len(run.agents) == 16
    assert all(agent.state.counters.steps == run.steps for agent in run.agents.values())
