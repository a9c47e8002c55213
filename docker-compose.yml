# astro-teleop across machines (or containers on one machine).
#
# A Zenoh router plus the four services, wired by explicit TCP endpoints (Docker does not carry
# UDP multicast, so scouting stays off). The operator-side gateway can run on the operator
# station instead: `astro-teleop gateway --connect tcp/<robot machine>:7447 --source webxr`
# (and `docker compose up router bridge ik preview` here).
#
# One image, built once (by the router's entry) and run by every service. Each container's
# health check is `astro-teleop health $ASTRO_TELEOP_HEALTH` (see the Dockerfile): the router
# answers a client session, a service publishes its diagnostics. The services start once the
# router is healthy; a crash loop shows as restarts and a health that never turns `healthy`.
#
# Without a bridge network (an engine with `"bridge": "none"`, as in `./teleop compose-test`):
#   docker compose -f docker-compose.yml -f docker-compose.host.yml up -d
#
# tests/test_compose.py parses this file and runs every service's command and health check as
# local processes, so it cannot rot without a red test.
name: astro-teleop

x-service: &service
  image: astro-teleop:latest
  restart: unless-stopped
  depends_on:
    router: {condition: service_healthy}

services:
  router:
    <<: *service
    build: .
    depends_on: {}
    command: ["router", "--listen", "tcp/0.0.0.0:7447"]
    environment:
      ASTRO_TELEOP_HEALTH: "router --connect tcp/127.0.0.1:7447"
    ports: ["7447:7447"]

  bridge:
    <<: *service
    command: ["bridge", "--mode", "peer", "--connect", "tcp/router:7447", "--robot-id", "astro"]
    environment:
      ASTRO_TELEOP_HEALTH: "bridge --connect tcp/router:7447 --robot-id astro --timeout-s 3"

  ik:
    <<: *service
    command: ["ik", "--mode", "peer", "--connect", "tcp/router:7447", "--robot-id", "astro"]
    environment:
      ASTRO_TELEOP_HEALTH: "ik --connect tcp/router:7447 --robot-id astro --timeout-s 3"

  preview:
    <<: *service
    command: ["preview", "--mode", "peer", "--connect", "tcp/router:7447", "--robot-id", "astro",
              "--host", "0.0.0.0", "--port", "8080"]
    environment:
      ASTRO_TELEOP_HEALTH: "preview --connect tcp/router:7447 --robot-id astro --timeout-s 3"
    ports: ["8080:8080"]

  gateway:
    <<: *service
    command: ["gateway", "--mode", "peer", "--connect", "tcp/router:7447", "--robot-id", "astro",
              "--source", "scripted"]
    environment:
      ASTRO_TELEOP_HEALTH: "gateway --connect tcp/router:7447 --robot-id astro --timeout-s 3"
