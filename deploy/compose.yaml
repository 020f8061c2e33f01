# One cloud service and a virtual fleet against it:
#   docker compose -f deploy/compose.yaml up --build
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
    ports:
      - "8080:8080"
    healthcheck:
      test: ["CMD", "curl", "-fsS", "http://127.0.0.1:8080/readyz"]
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
