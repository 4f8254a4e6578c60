# fe2-dolfinx on Debian 12 (bookworm) with Debian's dolfinx 0.5.2 stack.
#
#   podman build -t fe2-dolfinx .      (or docker build; see README "Container")
#   podman run --rm fe2-dolfinx        runs the main job (scripts/demo.sh, the same as `make demo`)
#
# Everything comes from apt; the project itself is installed with pip without network. The
# container runs as the non-root user fe2 (uid 1000); any other uid (--user) works as well: the
# caches (form compiler, numba, matplotlib) live in /cache and the working folder is /work, both
# writable by every user.
FROM debian:bookworm

# The apt packages: one list, in scripts/bootstrap.sh (the same script `make` runs).
COPY scripts/bootstrap.sh /tmp/bootstrap.sh
RUN bash /tmp/bootstrap.sh --system-only \
    && apt-get clean && rm -rf /var/lib/apt/lists/* /tmp/bootstrap.sh

# mpirun as root (docker run --user 0) needs the first two; the image's user does not.
ENV OMPI_ALLOW_RUN_AS_ROOT=1 \
    OMPI_ALLOW_RUN_AS_ROOT_CONFIRM=1 \
    OMPI_MCA_rmaps_base_oversubscribe=1 \
    PIP_DISABLE_PIP_VERSION_CHECK=1 \
    PYTHONDONTWRITEBYTECODE=1 \
    XDG_CACHE_HOME=/cache \
    NUMBA_CACHE_DIR=/cache/numba \
    MPLCONFIGDIR=/cache/matplotlib

# The project's git commit, for `fe2 doctor` (.git is not copied):
#   podman build --build-arg FE2_GIT_COMMIT=$(git rev-parse HEAD) -t fe2-dolfinx .
ARG FE2_GIT_COMMIT=""
ENV FE2_GIT_COMMIT=${FE2_GIT_COMMIT}

COPY . /opt/fe2-dolfinx
RUN python3 -m pip install --break-system-packages --no-deps --no-build-isolation --no-index /opt/fe2-dolfinx \
    && rm -rf /opt/fe2-dolfinx/build /opt/fe2-dolfinx/*.egg-info \
    && fe2 --version

# The user, the caches and the working folder (world-writable, /cache and /work sticky like
# /tmp, so that `--user $(id -u):$(id -g)` works too). The micro engine's numba kernels are
# compiled into /cache/numba here, so that no run compiles them.
RUN useradd --create-home --uid 1000 --user-group --shell /bin/bash fe2 \
    && mkdir -p /cache /work \
    && cd /tmp && python3 -m fe2_dolfinx.micro.backend --warm \
    && chmod -R a+rwX /cache && chmod 1777 /cache /work
USER fe2

# Outputs (out/) land in the working directory; mount a folder here to keep them.
WORKDIR /work
CMD ["bash", "/opt/fe2-dolfinx/scripts/demo.sh"]
