# The TPVP planning service.
#   docker build -f docker/Dockerfile -t tpvp .
#   docker run --rm -p 8000:8000 -v tpvp-data:/data tpvp
# Installs like the README: the CPU build of torch 2.13.0 first, then the project, on Debian
# (glibc >= 2.35 for open3d) with the system libraries open3d needs.
FROM python:3.11-slim-bookworm

ARG TORCH_VERSION=2.13.0
# The CPU wheel index: plain PyPI would pull a multi-GB CUDA build.
ARG TORCH_INDEX_URL=https://download.pytorch.org/whl/cpu

ENV PYTHONDONTWRITEBYTECODE=1 \
    PYTHONUNBUFFERED=1 \
    PIP_NO_CACHE_DIR=1 \
    PIP_DISABLE_PIP_VERSION_CHECK=1

RUN apt-get update \
    && DEBIAN_FRONTEND=noninteractive apt-get install -y --no-install-recommends \
        libgl1 libegl1 libgomp1 libusb-1.0-0 curl \
    && rm -rf /var/lib/apt/lists/*

RUN pip install --index-url "${TORCH_INDEX_URL}" "torch==${TORCH_VERSION}"

WORKDIR /app
COPY pyproject.toml setup.py README.md ./
COPY tpvp ./tpvp
COPY service ./service
COPY clients ./clients
# the SDK (clients/, its own distribution) and the project with the robot arm (the arm extra) in one
# command: pip takes the local SDK
RUN pip install ./clients ".[arm]" && python -c "import tpvp, tpvp_service.main, tpvp_client, open3d, pinocchio"

RUN useradd --create-home --uid 10001 tpvp && mkdir -p /data && chown tpvp /data
USER tpvp

# Safe defaults inside a container: bind all interfaces (the container network is the boundary),
# authentication on, SQLite under /data unless TPVP_DATABASE_URL selects PostgreSQL.
ENV TPVP_HOST=0.0.0.0 \
    TPVP_PORT=8000 \
    TPVP_DATA_DIR=/data \
    TPVP_AUTH=true
VOLUME ["/data"]
EXPOSE 8000

HEALTHCHECK --interval=10s --timeout=3s --start-period=20s --retries=3 \
    CMD curl -fsS "http://127.0.0.1:${TPVP_PORT}/healthz" || exit 1

CMD ["tpvp", "serve"]
