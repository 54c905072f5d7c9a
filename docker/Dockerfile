# IMPLANT stack images, built with the README's setup script (scripts/setup.sh) as a non-root user.
#
#   docker build -f docker/Dockerfile --target runtime -t localhost/implant:runtime .   # the nodes, implant-run, implant-bag
#   docker build -f docker/Dockerfile --target full -t localhost/implant:full .         # + training, evaluation, tests
#   docker run --rm -v "$PWD/runs:/home/implant/runs" localhost/implant:runtime stack   # the main job, recorded on the host
#
# BASE: any Debian-family image with Python 3.11-3.13 (python:3.11-bookworm by default; a plain Debian root from
# debootstrap works too: scripts/container-check.sh builds one where no registry is reachable). PIP_FIND_LINKS:
# a folder of wheels mounted into the build (e.g. a CPU torch wheel; PyPI's x86_64 torch is the CUDA build).
ARG BASE=docker.io/library/python:3.11-bookworm

FROM ${BASE} AS base
# What building implant_msgs needs; Debian's own python3 also needs its venv module.
RUN missing=""; \
    for tool in cmake g++ make git; do command -v "$tool" >/dev/null || missing="$missing $tool"; done; \
    python3 -c "import ensurepip, venv" 2>/dev/null || missing="$missing python3-venv python3-dev"; \
    if [ -n "$missing" ]; then \
      apt-get update && apt-get install -y --no-install-recommends $missing && rm -rf /var/lib/apt/lists/*; \
    fi
# MuJoCo's renderer without a display (implant-bag render of a 3D robot): Mesa's EGL, software-rendered.
RUN if ! ldconfig -p | grep -q libEGL_mesa || ! [ -e /usr/lib/x86_64-linux-gnu/dri/swrast_dri.so -o \
         -e /usr/lib/aarch64-linux-gnu/dri/swrast_dri.so ]; then \
      apt-get update && apt-get install -y --no-install-recommends libegl1 libegl-mesa0 libgl1-mesa-dri \
      && rm -rf /var/lib/apt/lists/*; \
    fi
# The home, the checkout and the run folder belong to the user before anything is copied or installed into them;
# a named volume mounted at /home/implant/runs starts out owned by the user too.
RUN useradd --create-home --uid 1000 implant \
    && mkdir -p /home/implant/implant /home/implant/runs \
    && chown -R implant:implant /home/implant
WORKDIR /home/implant/implant
COPY --chown=implant:implant . .
USER implant
ARG IMPLANT_COMMIT=unknown
ENV ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST \
    ROS_DOMAIN_ID=42 \
    PYTHONUNBUFFERED=1 \
    IMPLANT_COMMIT=${IMPLANT_COMMIT}

# The robot's image: the nodes, the recorder, implant-run and implant-bag; no torch, stable-baselines3 or Ray.
FROM base AS runtime
ARG PIP_FIND_LINKS=""
RUN PIP_FIND_LINKS="$PIP_FIND_LINKS" bash scripts/setup.sh runtime
# Run folders (runs/<timestamp>) go under the working directory: mount a volume here to keep them.
WORKDIR /home/implant
ENTRYPOINT ["bash", "/home/implant/implant/docker/entrypoint.sh"]
CMD ["stack"]

# Everything: training, evaluation and the test suite (entrypoint `train`, `make test` in the checkout).
FROM base AS full
ARG PIP_FIND_LINKS=""
RUN PIP_FIND_LINKS="$PIP_FIND_LINKS" bash scripts/setup.sh full
WORKDIR /home/implant
ENTRYPOINT ["bash", "/home/implant/implant/docker/entrypoint.sh"]
CMD ["stack"]
