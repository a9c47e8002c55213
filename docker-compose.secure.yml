# The stack over mutual TLS with access control: an override of docker-compose.yml.
#
#   astro-teleop certs --out .astro-teleop/certs --zenoh --router-host router   # once
#   chown -R 10001:10001 .astro-teleop/certs      # the image's user reads them (mode 0600)
#   docker compose -f docker-compose.yml -f docker-compose.secure.yml up -d
#
# (or keep the files yours and run the containers as you: ASTRO_TELEOP_UID=$(id -u)
# ASTRO_TELEOP_GID=$(id -g) docker compose ...). The certificates folder is mounted read-only
# at /certs; each container presents its role's certificate (the router: zenoh/router.pem, the
# gateway: zenoh/operator.pem, ...). The router listens on tls/ only and applies the access
# control made from the key table to the certificates in the folder's inventory; every service
# is a client of the router (no service listens), so no message goes around it. Clients check
# the router's name: issue its certificate for the host they connect to (--router-host router).
#
# On an engine without a bridge network, stack it on the host override and put the router on
# loopback: ASTRO_TELEOP_ROUTER_HOST=127.0.0.1 ASTRO_TELEOP_ROUTER_BIND=127.0.0.1
# ASTRO_TELEOP_PREVIEW_BIND=127.0.0.1 docker compose -f docker-compose.yml
# -f docker-compose.host.yml -f docker-compose.secure.yml up -d
#
# tests/test_compose.py runs these commands and health checks as local processes.
x-secure: &secure
  user: "${ASTRO_TELEOP_UID:-10001}:${ASTRO_TELEOP_GID:-10001}"
  volumes: ["${ASTRO_TELEOP_CERTS:-./.astro-teleop/certs}:/certs:ro"]

services:
  router:
    <<: *secure
    command: ["router", "--certs", "/certs", "--listen",
              "tls/${ASTRO_TELEOP_ROUTER_BIND:-0.0.0.0}:${ASTRO_TELEOP_ROUTER_PORT:-7447}"]
    environment:
      ASTRO_TELEOP_HEALTH: "router --certs /certs
        --connect tls/127.0.0.1:${ASTRO_TELEOP_ROUTER_PORT:-7447}"

  bridge:
    <<: *secure
    command: ["bridge", "--certs", "/certs", "--connect",
              "tls/${ASTRO_TELEOP_ROUTER_HOST:-router}:${ASTRO_TELEOP_ROUTER_PORT:-7447}",
              "--robot-id", "astro"]
    environment:
      ASTRO_TELEOP_HEALTH: "bridge --certs /certs
        --connect tls/${ASTRO_TELEOP_ROUTER_HOST:-router}:${ASTRO_TELEOP_ROUTER_PORT:-7447}
        --robot-id astro --timeout-s 3"

  ik:
    <<: *secure
    command: ["ik", "--certs", "/certs", "--connect",
              "tls/${ASTRO_TELEOP_ROUTER_HOST:-router}:${ASTRO_TELEOP_ROUTER_PORT:-7447}",
              "--robot-id", "astro"]
    environment:
      ASTRO_TELEOP_HEALTH: "ik --certs /certs
        --connect tls/${ASTRO_TELEOP_ROUTER_HOST:-router}:${ASTRO_TELEOP_ROUTER_PORT:-7447}
        --robot-id astro --timeout-s 3"

  preview:
    <<: *secure
    command: ["preview", "--certs", "/certs", "--connect",
              "tls/${ASTRO_TELEOP_ROUTER_HOST:-router}:${ASTRO_TELEOP_ROUTER_PORT:-7447}",
              "--robot-id", "astro", "--host", "${ASTRO_TELEOP_PREVIEW_BIND:-0.0.0.0}",
              "--port", "${ASTRO_TELEOP_PREVIEW_PORT:-8080}"]
    environment:
      ASTRO_TELEOP_HEALTH: "preview --certs /certs
        --connect tls/${ASTRO_TELEOP_ROUTER_HOST:-router}:${ASTRO_TELEOP_ROUTER_PORT:-7447}
        --robot-id astro --timeout-s 3"

  gateway:
    <<: *secure
    command: ["gateway", "--certs", "/certs", "--connect",
              "tls/${ASTRO_TELEOP_ROUTER_HOST:-router}:${ASTRO_TELEOP_ROUTER_PORT:-7447}",
              "--robot-id", "astro", "--source", "scripted"]
    environment:
      ASTRO_TELEOP_HEALTH: "gateway --certs /certs
        --connect tls/${ASTRO_TELEOP_ROUTER_HOST:-router}:${ASTRO_TELEOP_ROUTER_PORT:-7447}
        --robot-id astro --timeout-s 3"
