# One cloud service and a virtual fleet against it:
#   export EMS_FLEET_TOKEN=$(openssl rand -hex 32) EMS_ADMIN_TOKEN=$(openssl rand -hex 32)
#   docker compose -f deploy/compose.yaml up --build
# (podman: deploy/container/build.sh, then podman-compose; README "Deployment".)
# The tokens reach the containers as compose secrets (files under /run/secrets, read with
# EMS_*_TOKEN_FILE), never as plain environment values of the services. The cloud keeps its
# store (SQLite) in the volume `ems-state`.
# Scale the fleet with EMS_BUSES (buses per container) or `--scale fleet=N`.
services:
  ems-cloud:
    build:
      context: ..
      dockerfile: deploy/Dockerfile.cloud
    image: ems-cloud:latest
    environment:
      EMS_BIND: "0.0.0.0:8080"
      EMS_PLANNING: shared
      EMS_QUEUE_BOUND: "32"
      EMS_DATABASE_URL: "sqlite:///var/lib/ems/ems.db"
      EMS_FLEET_TOKEN_FILE: /run/secrets/fleet_token
      EMS_ADMIN_TOKEN_FILE: /run/secrets/admin_token
      EMS_SHUTDOWN_GRACE_S: "20"
    secrets:
      - fleet_token
      - admin_token
    volumes:
      - ems-state:/var/lib/ems
    ports:
      - "8080:8080"
    healthcheck:
      # The binary checks itself (the image has no curl): GET /readyz on EMS_BIND's port.
      test: ["CMD", "/usr/local/bin/ems-cloud", "healthcheck", "--path", "/readyz"]
      interval: 5s
      retries: 30
    stop_grace_period: 30s
  fleet:
    build:
      context: ..
      dockerfile: deploy/Dockerfile.bus
    image: ems-bus:latest
    depends_on:
      ems-cloud:
        condition: service_healthy
    environment:
      EMS_SERVER: "http://ems-cloud:8080"
      EMS_BUSES: "50"
      EMS_TIME_SCALE: "10"
      EMS_DURATION_S: "600"
      EMS_HEALTH_BIND: "0.0.0.0:9090"
      EMS_TOKEN_FILE: /run/secrets/fleet_token
    secrets:
      - fleet_token
secrets:
  fleet_token:
    environment: EMS_FLEET_TOKEN
  admin_token:
    environment: EMS_ADMIN_TOKEN
volumes:
  ems-state:
