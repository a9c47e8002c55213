# astro-teleop across machines (or containers on one machine).
#
# A Zenoh router plus the four services, wired by explicit TCP endpoints (Docker does not carry
# UDP multicast, so scouting stays off). The operator-side gateway can run on the operator
# station instead: `astro-teleop gateway --connect tcp/<robot machine>:7447 --source webxr`
# (and `docker compose up router bridge ik preview` here).
#
# tests/test_compose.py parses this file and runs every service's command as a local process
# against a local router, so it cannot rot without a red test.
name: astro-teleop

x-service: &service
  image: astro-teleop:latest
  build: .
  restart: unless-stopped
  depends_on: [router]
  environment:
    RUST_LOG: "warn"

services:
  router:
    <<: *service
    depends_on: []
    command: ["router", "--listen", "tcp/0.0.0.0:7447"]
    ports: ["7447:7447"]

  bridge:
    <<: *service
    command: ["bridge", "--mode", "peer", "--connect", "tcp/router:7447", "--robot-id", "astro"]

  ik:
    <<: *service
    command: ["ik", "--mode", "peer", "--connect", "tcp/router:7447", "--robot-id", "astro"]

  preview:
    <<: *service
    command: ["preview", "--mode", "peer", "--connect", "tcp/router:7447", "--robot-id", "astro",
              "--host", "0.0.0.0", "--port", "8080"]
    ports: ["8080:8080"]

  gateway:
    <<: *service
    command: ["gateway", "--mode", "peer", "--connect", "tcp/router:7447", "--robot-id", "astro",
              "--source", "scripted"]
