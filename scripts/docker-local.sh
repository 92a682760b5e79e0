#!/bin/sh
# Docker where no container registry can be reached but Debian's packages can: Debian's
# engine and compose, and a base image with Python made from Debian packages.
#
#   scripts/docker-local.sh engine   install docker.io, docker-compose, mmdebstrap if
#                                    missing; start dockerd (vfs storage) if none answers
#   scripts/docker-local.sh base     build $UWMAP_LOCAL_BASE from Debian bookworm
#   scripts/docker-local.sh stop     stop the dockerd this script started
#
# Needs root. Then: docker-compose build --build-arg BASE=$UWMAP_LOCAL_BASE (or set
# UWMAP_BASE_IMAGE in .env). A machine that can pull images needs none of this.
set -eu

BASE_IMAGE=${UWMAP_LOCAL_BASE:-uwmap-local/python-base:bookworm}
STATE=${UWMAP_DOCKER_STATE:-/tmp/uwmap-docker}
SUITE=${UWMAP_DEBIAN_SUITE:-bookworm}

say() { echo "docker-local: $*" >&2; }
die() { say "error: $*"; exit 1; }

need_root() { [ "$(id -u)" = 0 ] || die "run as root (it installs packages and starts dockerd)"; }

engine() {
    need_root
    mkdir -p "$STATE"
    if ! command -v dockerd >/dev/null || ! command -v docker-compose >/dev/null \
        || ! command -v mmdebstrap >/dev/null; then
        say "installing docker.io docker-compose mmdebstrap"
        apt-get update -q >"$STATE/apt.log" 2>&1 || die "apt-get update failed ($STATE/apt.log)"
        DEBIAN_FRONTEND=noninteractive apt-get install -y -q docker.io docker-compose mmdebstrap \
            >>"$STATE/apt.log" 2>&1 || die "apt-get install failed ($STATE/apt.log)"
    fi
    if docker info >/dev/null 2>&1; then
        say "an engine answers already"
        return
    fi
    say "starting dockerd (log: $STATE/dockerd.log)"
    dockerd --storage-driver vfs >"$STATE/dockerd.log" 2>&1 &
    echo $! >"$STATE/dockerd.pid"
    tries=0
    until docker info >/dev/null 2>&1; do
        tries=$((tries + 1))
        kill -0 "$(cat "$STATE/dockerd.pid")" 2>/dev/null || die "dockerd exited ($STATE/dockerd.log)"
        [ $tries -lt 60 ] || die "dockerd did not answer in 60 s ($STATE/dockerd.log)"
        sleep 1
    done
    say "dockerd is up (pid $(cat "$STATE/dockerd.pid"))"
}

base() {
    need_root
    if docker image inspect "$BASE_IMAGE" >/dev/null 2>&1; then
        say "$BASE_IMAGE exists"
        return
    fi
    mkdir -p "$STATE/base"
    say "building $BASE_IMAGE from Debian $SUITE"
    rm -f "$STATE/base/rootfs.tar"
    mmdebstrap --quiet --variant=apt --include=python3,python3-venv,ca-certificates,passwd \
        "$SUITE" "$STATE/base/rootfs.tar" >"$STATE/mmdebstrap.log" 2>&1 \
        || die "mmdebstrap failed ($STATE/mmdebstrap.log)"
    docker import "$STATE/base/rootfs.tar" "$BASE_IMAGE-rootfs" >/dev/null
    rm -f "$STATE/base/rootfs.tar"
    # pip reaches PyPI from a container only with this machine's certificate authorities
    cp /etc/ssl/certs/ca-certificates.crt "$STATE/base/ca-certificates.crt"
    printf 'FROM %s\nCOPY ca-certificates.crt /etc/ssl/certs/ca-certificates.crt\n' \
        "$BASE_IMAGE-rootfs" >"$STATE/base/Dockerfile"
    docker build --quiet -t "$BASE_IMAGE" "$STATE/base" >/dev/null
    docker image rm "$BASE_IMAGE-rootfs" >/dev/null
    say "$BASE_IMAGE built"
}

stop() {
    if [ -f "$STATE/dockerd.pid" ]; then
        pid=$(cat "$STATE/dockerd.pid")
        if kill "$pid" 2>/dev/null; then
            say "stopping dockerd (pid $pid)"
            while kill -0 "$pid" 2>/dev/null; do sleep 0.5; done
        fi
        rm -f "$STATE/dockerd.pid"
    fi
}

case "${1:-}" in
    engine) engine ;;
    base) base ;;
    stop) stop ;;
    *) die "usage: $0 engine|base|stop" ;;
esac
