# IMPLANT stack image: the same setup script as the README (scripts/setup.sh), run as a non-root user.
#   docker build -f docker/Dockerfile -t implant .
#   docker run --rm implant stack                    # the main job
#   docker run --rm implant sim --ros-args -p environment:=Walker2d
FROM python:3.11-bookworm

RUN apt-get update \
    && apt-get install -y --no-install-recommends cmake g++ make git \
    && rm -rf /var/lib/apt/lists/*

RUN useradd --create-home --uid 1000 implant
WORKDIR /home/implant/implant
COPY --chown=implant:implant Makefile pyproject.toml ./
COPY --chown=implant:implant requirements requirements
COPY --chown=implant:implant scripts scripts
COPY --chown=implant:implant implant_core implant_core
COPY --chown=implant:implant implant_msgs implant_msgs
COPY --chown=implant:implant implant_ros implant_ros
COPY --chown=implant:implant implant_sim_node implant_sim_node
COPY --chown=implant:implant implant_planner_node implant_planner_node
COPY --chown=implant:implant implant_perturbation_node implant_perturbation_node
COPY --chown=implant:implant training training
COPY --chown=implant:implant evaluation evaluation
COPY --chown=implant:implant implant_recording implant_recording
COPY --chown=implant:implant implant_bringup implant_bringup
COPY --chown=implant:implant models models
COPY --chown=implant:implant docker/entrypoint.sh docker/entrypoint.sh

USER implant
# PyPI's torch for x86_64 is the CUDA build (~3 GB). To build a smaller image, pass the index of PyTorch's CPU
# wheels: docker build --build-arg PIP_EXTRA_INDEX_URL=<cpu wheel index> ...
ARG PIP_EXTRA_INDEX_URL=""
RUN PIP_EXTRA_INDEX_URL="$PIP_EXTRA_INDEX_URL" bash scripts/setup.sh

ENV ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST \
    ROS_DOMAIN_ID=42 \
    PYTHONUNBUFFERED=1
ENTRYPOINT ["bash", "docker/entrypoint.sh"]
CMD ["stack"]
