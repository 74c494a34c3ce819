# syntax=docker/dockerfile:1
# ssao-service images.
#   docker build -t ssao-service:0.1.0 .                         Mesa llvmpipe (CPU), the default target
#   docker build --target gpu -t ssao-service:0.1.0-gpu .        NVIDIA EGL through libglvnd (falls back to Mesa)
# Runtime Debian packages come from packages/apt-runtime.txt, the same list scripts/bootstrap.sh installs.

ARG PYTHON_IMAGE=python:3.11-slim-bookworm

# ---- build: the package and its Python dependencies in a virtual environment ---------------------------------
FROM ${PYTHON_IMAGE} AS build
ENV PIP_NO_CACHE_DIR=1 \
    PIP_DISABLE_PIP_VERSION_CHECK=1 \
    PIP_ROOT_USER_ACTION=ignore
RUN python -m venv /opt/ssao
ENV PATH=/opt/ssao/bin:$PATH
WORKDIR /src
COPY pyproject.toml README.md ./
COPY service/ service/
COPY shaders/ shaders/
COPY packages/constraints.txt packages/
# A regular (not editable) install: the shaders travel inside the package as service.shaders. pip leaves
# the .pyc files in place, so a read-only container starts without compiling anything.
RUN pip install --no-cache-dir -c packages/constraints.txt . \
 && python -c "import service.cli, service.api.app, moderngl, trimesh, embreex"

# ---- base: Mesa EGL (llvmpipe), a non-root user, the venv ---------------------------------------------------
FROM ${PYTHON_IMAGE} AS base
SHELL ["/bin/bash", "-o", "pipefail", "-c"]
COPY packages/apt-runtime.txt /tmp/apt-runtime.txt
# Package names only: '#' starts a comment; one package a line.
RUN apt-get update \
 && sed -e 's/#.*//' /tmp/apt-runtime.txt | xargs -r apt-get install -y --no-install-recommends \
 && rm -rf /var/lib/apt/lists/* /tmp/apt-runtime.txt
RUN groupadd --system --gid 10001 ssao \
 && useradd --system --uid 10001 --gid ssao --home-dir /home/ssao --create-home --shell /usr/sbin/nologin ssao
COPY --from=build /opt/ssao /opt/ssao
ENV PATH=/opt/ssao/bin:$PATH \
    PYTHONUNBUFFERED=1 \
    PYTHONDONTWRITEBYTECODE=1 \
    HOME=/home/ssao \
    MESA_SHADER_CACHE_DIR=/tmp/mesa-shader-cache \
    NUMBA_CACHE_DIR=/tmp/numba-cache \
    SSAO_HOST=0.0.0.0 \
    SSAO_PORT=8000
WORKDIR /home/ssao
USER 10001:10001
EXPOSE 8000
# /healthz: the process is up (liveness). Readiness of the render pool is GET /readyz.
HEALTHCHECK --interval=15s --timeout=5s --start-period=60s --retries=3 \
  CMD ["python", "-c", "import os, urllib.request; urllib.request.urlopen('http://127.0.0.1:' + os.environ.get('SSAO_PORT', '8000') + '/healthz', timeout=4)"]
STOPSIGNAL SIGTERM
CMD ["ssao-service", "serve"]

# ---- gpu: NVIDIA's EGL through libglvnd -----------------------------------------------------------------------
# The NVIDIA container toolkit mounts libEGL_nvidia.so.0 and the driver when NVIDIA_DRIVER_CAPABILITIES has
# "graphics"; the vendor file below makes libglvnd's libEGL try it before Mesa (10_ sorts before 50_mesa).
# Without a GPU the same image falls back to llvmpipe: GET /readyz shows which renderer the pool got.
FROM base AS gpu
USER 0
# libglvnd0 and libgl1 are the vendor-neutral dispatch libraries NVIDIA's driver plugs into (libegl1 comes from
# apt-runtime.txt). Unpinned like that list: bookworm is a stable release that only takes fixes, and an exact
# Debian revision pin breaks the build as soon as a security update replaces it.
# hadolint ignore=DL3008
RUN apt-get update \
 && apt-get install -y --no-install-recommends libglvnd0 libgl1 \
 && rm -rf /var/lib/apt/lists/* \
 && mkdir -p /usr/share/glvnd/egl_vendor.d \
 && printf '%s\n' '{"file_format_version":"1.0.0","ICD":{"library_path":"libEGL_nvidia.so.0"}}' \
      > /usr/share/glvnd/egl_vendor.d/10_nvidia.json
ENV NVIDIA_VISIBLE_DEVICES=all \
    NVIDIA_DRIVER_CAPABILITIES=graphics,compute,utility
USER 10001:10001

# ---- runtime: the default target (last stage), Mesa llvmpipe ------------------------------------------------------
FROM base AS runtime
