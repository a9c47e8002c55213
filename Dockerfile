# One image for every astro-teleop service; the command picks the service:
#
#   docker build -t astro-teleop:latest .        (or `docker compose build`)
#   docker run --rm astro-teleop:latest router --listen tcp/0.0.0.0:7447
FROM python:3.11-slim
ENV PYTHONDONTWRITEBYTECODE=1 PYTHONUNBUFFERED=1 PIP_NO_CACHE_DIR=1 PIP_DISABLE_PIP_VERSION_CHECK=1

# The pin (Pinocchio) wheel's module links the system OpenMP runtime, libgomp.so.1.
RUN apt-get update \
    && apt-get install -y --no-install-recommends libgomp1 \
    && rm -rf /var/lib/apt/lists/*

WORKDIR /opt/astro-teleop
# The dependencies get their own layer, rebuilt only when pyproject.toml changes.
COPY pyproject.toml ./
RUN python -c "import tomllib; p = tomllib.load(open('pyproject.toml', 'rb')); \
print(*p['project']['dependencies'], sep='\n')" > requirements.txt \
    && pip install -r requirements.txt "setuptools>=69" wheel
COPY README.md ./
COPY common ./common
COPY services ./services
RUN pip install --no-deps --no-build-isolation . && rm -rf build ./*.egg-info
# The WebXR page's JavaScript (three.js, msgpack): the pinned npm tarballs, checked against
# their pinned sha512, in the folder the gateway serves from (no CDN at run time).
ENV ASTRO_TELEOP_WEBXR_VENDOR=/opt/astro-teleop/webxr-vendor
RUN python -m astro_teleop.services.tracker_gateway.webxr_vendor

# Services run as an unprivileged user; calibration files go to its home (~/.astro-teleop).
RUN useradd --create-home --uid 10001 --user-group teleop
# The IK's compiled kernels (numba), built once here into a cache the services read, so no
# container compiles them at start-up.
ENV NUMBA_CACHE_DIR=/opt/astro-teleop/numba-cache
RUN python -c "import astro_teleop.services.ik_server.ik.kernels" \
    && chown -R teleop:teleop "$NUMBA_CACHE_DIR"
USER teleop
ENV HOME=/home/teleop
WORKDIR /home/teleop

# Zenoh router, WebXR page (HTTPS + WebSocket), browser preview
EXPOSE 7447 8443 8080

# `astro-teleop health <service> [flags]` answers 0 (healthy) or 1 within its --timeout-s. Which
# service, and how to reach it, is the container's business: set ASTRO_TELEOP_HEALTH to those
# arguments, e.g. "bridge --connect tcp/router:7447" (docker-compose.yml does, per service).
# Without it the check fails, saying that a service name is required.
HEALTHCHECK --interval=5s --timeout=10s --start-period=120s --retries=3 \
    CMD astro-teleop health $ASTRO_TELEOP_HEALTH

ENTRYPOINT ["astro-teleop"]
CMD ["--help"]
