# N replicas of the service behind haproxy, with CPU / memory limits and health checks, and a
# bounded load generator. From the repo root:
#
#   docker compose -f docker/compose.yaml up -d --build             # 3 replicas + balancer
#   docker compose -f docker/compose.yaml up -d --scale depthprior=4
#   docker compose -f docker/compose.yaml --profile loadtest run --rm loadgen
#   docker compose -f docker/compose.yaml down
#
# The balancer listens on 127.0.0.1:8080 of the host. The load generator shares the
# balancer's network namespace, so its test aims at 127.0.0.1 too. Validated offline in CI
# with `docker-compose config -q`.
services:
  depthprior:
    build:
      context: ..
      dockerfile: docker/Dockerfile
      target: runtime
    image: depthprior:0.1.0
    deploy:
      replicas: 3
      resources:
        # One whole CPU each: the server's default worker count follows the CFS quota (1).
        limits:
          cpus: "1"
          memory: 512M
        reservations:
          cpus: "1"
          memory: 512M
    environment:
      # One admitted job per worker (1 under cpus: 1): the excess gets 503 + Retry-After at once
      # rather than queueing toward a 504 (docs/service.md, load test).
      DEPTHPRIOR_MAX_INFLIGHT: "1"
      # haproxy checks readiness every 1 s and drops a replica at the first failure.
      DEPTHPRIOR_DRAIN_DELAY_MS: "3000"
      DEPTHPRIOR_SHUTDOWN_TIMEOUT_MS: "20000"
      DEPTHPRIOR_BODY_TIMEOUT_MS: "10000"
    read_only: true
    user: "10001:10001"
    cap_drop: [ALL]
    security_opt: ["no-new-privileges:true"]
    stop_signal: SIGTERM
    # > drain delay (3 s) + shutdown timeout (20 s).
    stop_grace_period: 30s
    expose: ["8080"]
    healthcheck:
      # Readiness here (the image's own HEALTHCHECK is liveness): `depends_on: service_healthy`
      # then waits for loaded, warmed-up models.
      test: ["CMD", "bash", "-c", "exec 3<>/dev/tcp/127.0.0.1/8080 && printf 'GET /health/ready HTTP/1.0\\r\\n\\r\\n' >&3 && head -n 1 <&3 | grep -q ' 200 '"]
      interval: 5s
      timeout: 3s
      retries: 3
      start_period: 30s

  lb:
    image: haproxy:2.8
    volumes:
      - ./haproxy.cfg:/usr/local/etc/haproxy/haproxy.cfg:ro
    ports:
      - "127.0.0.1:8080:8080"
    depends_on:
      depthprior:
        condition: service_healthy
    deploy:
      resources:
        limits:
          cpus: "0.5"
          memory: 128M
    cap_drop: [ALL]
    security_opt: ["no-new-privileges:true"]
    healthcheck:
      test: ["CMD", "bash", "-c", "exec 3<>/dev/tcp/127.0.0.1/8080 && printf 'GET /lb-health HTTP/1.0\\r\\n\\r\\n' >&3 && head -n 1 <&3 | grep -q ' 200 '"]
      interval: 5s
      timeout: 3s
      retries: 3

  loadgen:
    build:
      context: ..
      dockerfile: docker/Dockerfile
      target: loadgen
    image: depthprior-loadgen:0.1.0
    profiles: ["loadtest"]
    network_mode: "service:lb"
    depends_on:
      lb:
        condition: service_healthy
    environment:
      # Behind the balancer: 3 replicas x 1 worker; the 4x overload level is then 12.
      LOADTEST_WORKERS: "3"
      LOADTEST_LEVELS: "1 3 6 12"
    # 20 s per level, 4 levels, then a few sequential requests: about 2 minutes, then it exits.
    command: ["20", "http://127.0.0.1:8080"]
    deploy:
      resources:
        limits:
          cpus: "1"
          memory: 256M
