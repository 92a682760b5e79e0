# The default mission as separate containers: a Zenoh router, the source, the shaper, one
# agent per robot, the Rerun web viewer (http://localhost:9090) and the report.
#
#   docker compose up          # the run folder, report and recording land in ./runs/$RUN
#
# Settings come from the environment or from .env beside this file (see there).
# Every command is the `uwmap` command one would type by hand on a host of its own.

x-uwmap: &uwmap
  image: uwmap:${UWMAP_TAG:-latest}
  build:
    context: .
    args:
      BASE: ${UWMAP_BASE_IMAGE:-python:3.12-slim}
  user: "${UWMAP_UID:-1000}:${UWMAP_GID:-1000}"
  volumes:
    - ${UWMAP_RUNS:-./runs}:/runs
    - ${UWMAP_MISSIONS:-./missions}:/missions:ro
  init: true

services:
  router:
    <<: *uwmap
    command: uwmap router --listen tcp/0.0.0.0:7447

  viewer:
    <<: *uwmap
    command: rerun --serve-web --bind 0.0.0.0 --port 9876 --web-viewer-port 9090
    ports:
      - "${UWMAP_VIEWER_PORT:-9090}:9090"
      - "${UWMAP_VIEWER_GRPC_PORT:-9876}:9876"

  source:
    <<: *uwmap
    depends_on: [router, viewer]
    command: >
      uwmap source --mission ${MISSION:-paper} --set strategy.name=${STRATEGY:-multi}
      ${UWMAP_SET:-} --mode client --connect tcp/router:7447 --out /runs/${RUN:-compose}
      --viewer-url rerun+http://viewer:9876/proxy --viewer-save-dir /runs/${RUN:-compose}
      --run-id ${RUN:-compose}

  shaper:
    <<: *uwmap
    depends_on: [router, viewer]
    command: >
      uwmap shaper --mission ${MISSION:-paper} --set strategy.name=${STRATEGY:-multi}
      ${UWMAP_SET:-} --mode client --connect tcp/router:7447 --out /runs/${RUN:-compose}
      --viewer-url rerun+http://viewer:9876/proxy --viewer-save-dir /runs/${RUN:-compose}
      --run-id ${RUN:-compose}

  agent:
    <<: *uwmap
    depends_on: [router, viewer]
    scale: ${ROBOTS:-4}
    command: >
      uwmap agent --robot auto --mission ${MISSION:-paper} --set strategy.name=${STRATEGY:-multi}
      ${UWMAP_SET:-} --mode client --connect tcp/router:7447 --out /runs/${RUN:-compose}
      --viewer-url rerun+http://viewer:9876/proxy --viewer-save-dir /runs/${RUN:-compose}
      --run-id ${RUN:-compose}

  report:
    <<: *uwmap
    depends_on:  # the source ends last: once the others have written their outputs
      source:
        condition: service_completed_successfully
    command: uwmap report /runs/${RUN:-compose}
