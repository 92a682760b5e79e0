"""``docker compose up`` runs the default mission as separate containers and leaves the
same figures as ``uwmap run``. No image can be pulled here, so the engine and a base image
come from Debian packages (``scripts/docker-local.sh``); the test skips only where no engine
can be started at all (no root, no apt-get, no engine running)."""

from __future__ import annotations

import json
import os
import secrets
import shutil
import subprocess
from pathlib import Path

import pytest
from helpers import run_uwmap

ROOT = Path(__file__).resolve().parents[1]
SCRIPT = ROOT / "scripts" / "docker-local.sh"
LOCAL_BASE = "uwmap-local/python-base:bookworm"

pytestmark = pytest.mark.slow


def _engine_answers() -> bool:
    docker = shutil.which("docker")
    if docker is None:
        return False
    return subprocess.run([docker, "info"], capture_output=True, check=False).returncode == 0


def _compose_command() -> list[str]:
    if subprocess.run(["docker", "compose", "version"], capture_output=True).returncode == 0:
        return ["docker", "compose"]
    if shutil.which("docker-compose"):
        return ["docker-compose"]
    pytest.fail("a Docker engine answers but neither `docker compose` nor docker-compose exists")


@pytest.fixture(scope="module")
def engine():
    """A Docker engine and the local base image; the daemon stopped after if we started it."""
    started_here = False
    if not _engine_answers():
        if os.geteuid() != 0 or shutil.which("apt-get") is None:
            pytest.skip("no Docker engine answers and none can be started (needs root and apt-get)")
        started = subprocess.run(
            [str(SCRIPT), "engine"], capture_output=True, text=True, check=False, timeout=900
        )
        started_here = started.returncode == 0
        if not started_here:
            subprocess.run([str(SCRIPT), "stop"], check=False, timeout=120)
            pytest.skip(f"no Docker engine could be started here: {started.stderr.strip()[-500:]}")
    if os.geteuid() == 0 and shutil.which("mmdebstrap"):
        subprocess.run([str(SCRIPT), "base"], check=True, timeout=900)
        base = LOCAL_BASE
    else:
        base = "python:3.12-slim"  # an engine that can pull
    yield base
    if started_here:
        subprocess.run([str(SCRIPT), "stop"], check=False, timeout=120)


def test_compose_up_runs_the_default_mission_as_uwmap_run_does(engine, tmp_path):
    runs = tmp_path / "runs"
    runs.mkdir()
    runs.chmod(0o777)  # the containers' user writes there
    project = f"uwmaptest{secrets.token_hex(3)}"
    env = {
        **os.environ,
        "UWMAP_BASE_IMAGE": engine,
        "UWMAP_TAG": project,
        "UWMAP_RUNS": str(runs),
        "UWMAP_VIEWER_PORT": "0",
        "UWMAP_VIEWER_GRPC_PORT": "0",
        "RUN": "default",
        # docker-compose v1 gives the engine 60 s an answer; a loaded 2-core machine's
        # engine took longer to create a container (the test failed, not the stack)
        "COMPOSE_HTTP_TIMEOUT": os.environ.get("COMPOSE_HTTP_TIMEOUT", "600"),
    }
    compose = [*_compose_command(), "--project-name", project, "--project-directory", str(ROOT)]
    compose += ["--file", str(ROOT / "docker-compose.yml")]

    def run(*args: str, timeout: float) -> subprocess.CompletedProcess:
        return subprocess.run(
            [*compose, *args], env=env, cwd=ROOT, capture_output=True, text=True, timeout=timeout
        )

    try:
        built = run("build", timeout=1800)
        assert built.returncode == 0, built.stdout[-3000:] + built.stderr[-3000:]
        up = run("up", "--detach", timeout=1800)  # returns once the report has started
        assert up.returncode == 0, up.stderr[-3000:]
        waited = subprocess.run(
            ["docker", "wait", f"{project}_report_1"], capture_output=True, text=True, timeout=600
        )
        if waited.returncode != 0:  # compose v2 names containers with dashes
            waited = subprocess.run(
                ["docker", "wait", f"{project}-report-1"], capture_output=True, text=True
            )
        logs = run("logs", "--no-color", timeout=120).stdout
        assert waited.stdout.strip() == "0", logs[-5000:]
    finally:
        run("down", "--volumes", "--rmi", "all", "--remove-orphans", timeout=600)

    run_dir = runs / "default"
    assert (run_dir / "report.md").is_file() and (run_dir / "recording.rrd").is_file()
    composed = json.loads((run_dir / "metrics.json").read_text())
    reference = run_uwmap(
        "run", "--quiet", "--no-recording", "--out", str(tmp_path / "reference"), timeout_s=900
    )
    assert reference.returncode == 0, reference.stderr
    ran = json.loads((tmp_path / "reference" / "metrics.json").read_text())
    assert composed["frames"] == ran["frames"] and composed["steps"] == ran["steps"]
    for figure in ("inter_robot_edges", "images_sent"):
        assert composed[figure] == pytest.approx(ran[figure], rel=0.05), figure
    assert composed["position_error_px"]["mean"] == pytest.approx(
        ran["position_error_px"]["mean"], rel=0.05
    )
