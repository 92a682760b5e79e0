#!/usr/bin/env bash
# Screenshot of the Rerun viewer on a run's recording -> docs/viewer.jpg.
#
#   docs/screenshot.sh [RUN_DIR [OUT.jpg|OUT.png [STEP]]]
#
# With RUN_DIR, shows RUN_DIR/recording.rrd (merged first if needed) at STEP (default: the
# last). Without, first logs a synthetic mission (the paper mission's scene and paths,
# frames from the real camera, estimates = truth + drift) through RerunViewer, one viewer
# per process name, into a temporary run folder, and merges it. The docs' picture is of a
# real run: `uwmap run --out DIR` (the default mission), then `docs/screenshot.sh DIR`.
# The viewer saves PNG; an OUT ending in .jpg is converted (JPEG quality 85, ~0.4 MB).
#
# Needs a Vulkan driver, software is fine: Debian `apt-get install -y mesa-vulkan-drivers`
# (lavapipe). No X server: the viewer runs headless (rerun.experimental.ViewerClient).
set -euo pipefail
cd "$(dirname "$0")/.."
PY=${PY:-.venv/bin/python}
RUN_DIR=${1:-}
OUT=${2:-docs/viewer.jpg}
STEP=${3:-}
export PATH="$(dirname "$PY"):$PATH" # the viewer is the wheel's `rerun` binary
export XDG_RUNTIME_DIR=${XDG_RUNTIME_DIR:-$(mktemp -d)}

if [[ -z "$RUN_DIR" ]]; then
  RUN_DIR=$(mktemp -d)/synthetic
  "$PY" - "$RUN_DIR" <<'EOF'
import argparse, math, sys
from pathlib import Path

import cv2
import numpy as np

from uwmap.mission.loading import load_mission
from uwmap.viewer.flags import add_viewer_args, viewer_from_args
from uwmap.launch.recording import merge_recordings
from uwmap.mosaic_source.camera import camera_from_config
from uwmap.mission.paths import team_paths
from uwmap.mosaic_source.scene_cache import cache_dir, cached_scene
from uwmap.common.vertex import VertexRef

run_dir = Path(sys.argv[1])
mission = load_mission()
parser = argparse.ArgumentParser()
add_viewer_args(parser)
args = parser.parse_args(["--run-id", "screenshot"])


def viewer(process):
    return viewer_from_args(args, mission=mission.name, process=process, recording_dir=run_dir)


sc = mission.scene
scene = cached_scene(width_px=sc.width_px, height_px=sc.height_px, seed=sc.seed,
                     directory=cache_dir(sc.cache_dir))
paths = team_paths(mission.robots, width_px=sc.width_px, height_px=sc.height_px,
                   frame_px=mission.camera.frame_px)
camera = camera_from_config(mission.camera)
ids = mission.robot_ids
steps = 300  # a mission in progress: most robots mid-survey
launch = viewer("launch")
launch.send_blueprint(ids, scene_size_px=(sc.width_px, sc.height_px))
launch.close()
source = viewer("source")
source.log_scene(scene, downsample=4)
source.close()

rng = np.random.default_rng(0)
drift = {r: np.cumsum(rng.normal(0, 0.6, (paths[i].frames, 3)), axis=0) for i, r in enumerate(ids)}
drift = {r: d * [1, 1, 0.004] for r, d in drift.items()}


def estimate(robot, vertex):
    path = paths[ids.index(robot)]
    pose = path.pose(vertex)
    dx, dy, dth = drift[robot][vertex]
    return (pose.x_px + dx, pose.y_px + dy, pose.heading_rad + dth, pose.scale)


jpeg = {}
for i, r in enumerate(ids):
    for v in range(paths[i].frames):
        frame = camera.render(scene, paths[i].pose(v), robot=r, step=v)
        jpeg[r, v] = cv2.imencode(".jpg", frame, [cv2.IMWRITE_JPEG_QUALITY, 30])[1].tobytes()

for i, r in enumerate(ids):
    agent = viewer(f"agent_{r}")
    path = paths[i]
    held, inter = [], []
    for step in range(steps):
        v = path.vertex_at(step)
        agent.set_step(step, float(step))
        if v is None:
            continue
        ref = VertexRef(r, v)
        held.append(ref)
        agent.log_tile(r, ref, jpeg[r, v], mission.camera.frame_px, estimate(r, v))
        for j, peer in enumerate(ids):  # now and then a peer's image arrives
            pv = paths[j].vertex_at(step)
            if peer != r and pv is not None and pv % 12 == 0:
                near = min(np.linalg.norm(paths[j].xy_px[pv] - path.xy_px[: v + 1], axis=1))
                if near < 300:
                    pref = VertexRef(peer, pv)
                    held.append(pref)
                    inter.append((ref, pref))  # as if registered on arrival
                    agent.log_tile(r, pref, jpeg[peer, pv], 128, estimate(peer, pv))
                    agent.log_event(f"robot {r}: image {peer}/{pv} received", "INFO")
        if step % 10 == 9:
            agent.move_tiles(r, {h: estimate(h.robot, h.vertex) for h in held})
        own = [h for h in held if h.robot == r]
        verts = {h: estimate(h.robot, h.vertex)[:2] for h in held}
        edges = [(a, b, "incremental") for a, b in zip(own, own[1:])]
        edges += [(own[k], own[k - 40], "loop") for k in range(60, len(own), 25)]
        edges += [(a, b, "inter_robot") for a, b in inter]
        agent.log_graph(r, verts, edges)
        x, y, th, _ = estimate(r, v)
        agent.log_pose(r, x, y, th)
        agent.log_truth(r, path.xy_px[: v + 1])
        agent.log_peer_trajectories(r, {
            peer: np.array([estimate(peer, k)[:2] for k in range((paths[j].vertex_at(step) or 0) + 1)])
            for j, peer in enumerate(ids) if peer != r and paths[j].vertex_at(step) is not None
        })
    agent.close()

shaper = viewer("shaper")
for step in range(steps):
    shaper.set_step(step, float(step))
    for a in ids:
        for b in ids:
            if a < b:
                sent = min(600.0, max(0.0, rng.normal(480, 90)))
                shaper.log_link((a, b), sent, 600.0, max(0.0, rng.normal(300, 200)))
    if step % 37 == 0:
        shaper.log_event(f"step {step}: message rejected: bad_jpeg", "WARN")
shaper.close()
print(merge_recordings(run_dir))
EOF
fi

"$PY" - "$RUN_DIR" "$OUT" "$STEP" <<'EOF'
import sys, time
from pathlib import Path

from rerun.experimental import ViewerClient

from uwmap.launch.recording import recording_path

recording = recording_path(Path(sys.argv[1])).resolve()
out = Path(sys.argv[2]).resolve()
viewer = ViewerClient.spawn(headless=True, port=9877, hide_welcome_screen=True)
try:
    viewer.open(str(recording))
    time.sleep(3)  # the blueprint and the chunks arrive
    if sys.argv[3]:
        viewer.set_time("step", sequence=int(sys.argv[3]), play_state="paused")
    else:
        viewer.set_time("step", sequence=10**9, play_state="paused")
    time.sleep(8)  # software rendering decodes the JPEG tiles over a few frames
    png = out if out.suffix.lower() == ".png" else out.with_suffix(".tmp.png")
    viewer.save_screenshot(str(png))
finally:
    viewer.quit()
if png != out:
    import cv2

    cv2.imwrite(str(out), cv2.imread(str(png)), [cv2.IMWRITE_JPEG_QUALITY, 85])
    png.unlink()
print(out)
EOF
