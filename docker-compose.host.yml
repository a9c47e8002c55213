# Host networking: every container shares the host's network and every endpoint is on loopback
# (for an engine without a bridge network, such as the one `./teleop compose-test` starts):
#
#   ASTRO_TELEOP_ROUTER_PORT=7447 ASTRO_TELEOP_PREVIEW_PORT=8080 \
#     docker compose -f docker-compose.yml -f docker-compose.host.yml up -d
#
# The commands and health checks are docker-compose.yml's with the router on
# tcp/127.0.0.1:$ASTRO_TELEOP_ROUTER_PORT, the preview on 127.0.0.1:$ASTRO_TELEOP_PREVIEW_PORT,
# and each peer listening on loopback only (by default a peer listens on every interface);
# tests/test_compose.py checks that they match. `ports: !reset []` needs Compose >= 2.24.
services:
  router:
    network_mode: host
    ports: !reset []
    build: {context: ., network: host}
    command: ["router", "--listen", "tcp/127.0.0.1:${ASTRO_TELEOP_ROUTER_PORT:-7447}"]
    environment:
      ASTRO_TELEOP_HEALTH: "router --connect tcp/127.0.0.1:${ASTRO_TELEOP_ROUTER_PORT:-7447}"

  bridge:
    network_mode: host
    command: ["bridge", "--mode", "peer", "--connect",
              "tcp/127.0.0.1:${ASTRO_TELEOP_ROUTER_PORT:-7447}", "--robot-id", "astro",
              "--listen", "tcp/127.0.0.1:0"]
    environment:
      ASTRO_TELEOP_HEALTH: "bridge --connect tcp/127.0.0.1:${ASTRO_TELEOP_ROUTER_PORT:-7447}
        --robot-id astro --timeout-s 3"

  ik:
    network_mode: host
    command: ["ik", "--mode", "peer", "--connect",
              "tcp/127.0.0.1:${ASTRO_TELEOP_ROUTER_PORT:-7447}", "--robot-id", "astro",
              "--listen", "tcp/127.0.0.1:0"]
    environment:
      ASTRO_TELEOP_HEALTH: "ik --connect tcp/127.0.0.1:${ASTRO_TELEOP_ROUTER_PORT:-7447}
        --robot-id astro --timeout-s 3"

  preview:
    network_mode: host
    ports: !reset []
    command: ["preview", "--mode", "peer", "--connect",
              "tcp/127.0.0.1:${ASTRO_TELEOP_ROUTER_PORT:-7447}", "--robot-id", "astro",
              "--host", "127.0.0.1", "--port", "${ASTRO_TELEOP_PREVIEW_PORT:-8080}",
              "--listen", "tcp/127.0.0.1:0"]
    environment:
      ASTRO_TELEOP_HEALTH: "preview --connect tcp/127.0.0.1:${ASTRO_TELEOP_ROUTER_PORT:-7447}
        --robot-id astro --timeout-s 3"

  gateway:
    network_mode: host
    command: ["gateway", "--mode", "peer", "--connect",
              "tcp/127.0.0.1:${ASTRO_TELEOP_ROUTER_PORT:-7447}", "--robot-id", "astro",
              "--source", "scripted", "--listen", "tcp/127.0.0.1:0"]
    environment:
      ASTRO_TELEOP_HEALTH: "gateway --connect tcp/127.0.0.1:${ASTRO_TELEOP_ROUTER_PORT:-7447}
        --robot-id astro --timeout-s 3"
