# One image for every process of a mission: `uwmap router|source|shaper|agent|report`
# and the Rerun web viewer (`rerun`, which ships with rerun-sdk).
#
#   docker build -t uwmap .                                  # on python:3.12-slim
#   docker build --build-arg BASE=my/python-base -t uwmap .  # any Debian-like image
#                                                            # with python3 and venv
ARG BASE=python:3.12-slim
FROM ${BASE}

ENV VIRTUAL_ENV=/opt/uwmap \
    PATH=/opt/uwmap/bin:$PATH \
    PIP_NO_CACHE_DIR=1 \
    PIP_DISABLE_PIP_VERSION_CHECK=1 \
    PYTHONUNBUFFERED=1 \
    XDG_CACHE_HOME=/tmp/uwmap-cache \
    MPLCONFIGDIR=/tmp/uwmap-cache/matplotlib \
    OPENBLAS_NUM_THREADS=1

RUN python3 -m venv /opt/uwmap
# the dependencies first: a change to the code does not download them again
COPY pyproject.toml README.md /src/
RUN mkdir -p /src/uwmap && touch /src/uwmap/__init__.py \
    && pip install /src && pip uninstall --yes uwmap
COPY uwmap /src/uwmap
# (setuptools would take the stub's build/ for up to date: the copies keep older times)
RUN rm -rf /src/build /src/*.egg-info && pip install --no-deps /src && rm -rf /src \
    && uwmap --version

# any user id may run it (compose passes the host user's, so the run folder is theirs)
RUN (command -v useradd >/dev/null && useradd --create-home --uid 1000 uwmap) \
    || echo "uwmap:x:1000:1000::/tmp:/bin/sh" >> /etc/passwd
USER 1000
WORKDIR /tmp
EXPOSE 7447 9090 9876
CMD ["uwmap", "--help"]
