# pickgraph: one image for the planner service, the zenoh router and the client CLI.
#
#   docker build -t pickgraph .
#   docker run --rm pickgraph --help
#   docker compose up          # two routers and two instances: see compose.yaml
#
# The entry point is the `pickgraph` command; the process runs as an unprivileged user and stops
# within 2 s of the SIGTERM that `docker stop` sends.
FROM python:3.11-slim

# The CPU build of torch, pinned as ./dev pins it (PyPI's default Linux wheel is a multi-GB CUDA build).
ARG TORCH_SPEC="torch==2.13.0"
ARG TORCH_INDEX="https://download.pytorch.org/whl/cpu"

ENV PYTHONDONTWRITEBYTECODE=1 \
    PYTHONUNBUFFERED=1 \
    PIP_NO_CACHE_DIR=1 \
    PIP_DISABLE_PIP_VERSION_CHECK=1

RUN pip install --index-url "$TORCH_INDEX" "$TORCH_SPEC"

WORKDIR /src
COPY pyproject.toml README.md LICENSE CHANGELOG.md ./
COPY pickgraph pickgraph
COPY policy policy
COPY cmdline cmdline
COPY proto proto
COPY service service
COPY clients clients
COPY plugins plugins
COPY ros2 ros2
# sapien pulls the GUI opencv-python; the service wants the headless build to provide cv2 (as ./dev).
RUN pip install . \
    && if pip show -q opencv-python 2>/dev/null; then \
         pip uninstall -y opencv-python && pip install --force-reinstall --no-deps opencv-python-headless; \
       fi \
    && python -c "import cv2, torch, zenoh, pickgraph" \
    && useradd --system --uid 10001 --home-dir /var/lib/pickgraph --create-home pickgraph \
    && install -d -o pickgraph -g pickgraph /var/lib/pickgraph/models
# (a named volume mounted on /var/lib/pickgraph/models starts with this owner: the model store)

USER pickgraph
WORKDIR /var/lib/pickgraph
# 7447: zenoh (routers, or an instance in peer mode); 9464: Prometheus metrics (--metrics-port).
EXPOSE 7447 9464
ENTRYPOINT ["pickgraph"]
CMD ["--help"]
