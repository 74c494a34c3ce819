# ssao-service behind nginx.
#   docker compose up -d --build                     2 replicas (deploy.replicas) + nginx on http://localhost:8080
#   docker compose up -d --scale ssao=4 && docker compose exec nginx nginx -s reload
#   docker stack deploy -c docker-compose.yml ssao   Swarm (build the image and push it first: see docs/deployment.md)
#   GPU replica: docker-compose.gpu.yml (the "gpu" profile); kept apart because `docker stack` rejects
#   profiles and device reservations.
# This file stays inside what both Compose and `docker stack deploy` accept: no container_name, no profiles,
# list-form depends_on, an image name for every service, settings in deploy:.

x-ssao-environment: &ssao-environment
  SSAO_HOST: 0.0.0.0
  SSAO_PORT: "8000"
  # Two render workers of two llvmpipe threads each per replica, for its 2-CPU limit (one frame's serial parts
  # overlap the other's: service/settings.py); scale with replicas.
  SSAO_WORKERS: "2"
  SSAO_LP_NUM_THREADS: "2"
  SSAO_QUEUE_SIZE: "8"
  SSAO_REQUEST_TIMEOUT_S: "60"
  SSAO_MAX_UPLOAD_BYTES: "67108864"
  SSAO_MESH_CACHE_BYTES: "536870912"
  SSAO_LOG_JSON: "true"
  # JSON list, e.g. SSAO_API_KEYS='["k1","k2"]' in the shell that runs compose; empty: no key required.
  SSAO_API_KEYS: ${SSAO_API_KEYS:-[]}

x-ssao-healthcheck: &ssao-healthcheck
  test:
    - CMD
    - python
    - -c
    - "import urllib.request; urllib.request.urlopen('http://127.0.0.1:8000/healthz', timeout=4)"
  interval: 15s
  timeout: 5s
  retries: 3
  start_period: 60s

services:
  ssao:
    image: ${SSAO_IMAGE:-ssao-service:0.1.0}
    build:
      context: .
      target: runtime
    environment: *ssao-environment
    expose:
      - "8000"
    healthcheck: *ssao-healthcheck
    stop_grace_period: 35s
    init: true
    deploy:
      replicas: 2
      # DNS answers every replica's address (not one virtual IP), so nginx sees each replica and the
      # consistent hash can keep a mesh on one of them.
      endpoint_mode: dnsrr
      resources:
        limits:
          cpus: "2"
          memory: 4G
        reservations:
          cpus: "1"
          memory: 1G
      restart_policy:
        condition: any
        delay: 5s
      update_config:
        parallelism: 1
        order: start-first

  nginx:
    image: nginx:1.28-alpine
    depends_on:
      - ssao
    ports:
      - "8080:80"
    configs:
      - source: nginx-conf
        target: /etc/nginx/nginx.conf
      - source: ssao-upstream
        target: /etc/nginx/ssao-upstream.conf
      - source: ssao-servers
        target: /etc/nginx/ssao-servers.conf
      - source: ssao-proxy
        target: /etc/nginx/ssao-proxy.conf
    healthcheck:
      test: ["CMD", "wget", "-q", "-O", "/dev/null", "http://127.0.0.1/nginx-healthz"]
      interval: 15s
      timeout: 5s
      retries: 3
    deploy:
      replicas: 1
      resources:
        limits:
          cpus: "1"
          memory: 256M
      restart_policy:
        condition: any
        delay: 5s

configs:
  nginx-conf:
    file: ./deploy/nginx/nginx.conf
  ssao-upstream:
    file: ./deploy/nginx/ssao-upstream.conf
  ssao-servers:
    file: ./deploy/nginx/ssao-servers.conf
  ssao-proxy:
    file: ./deploy/nginx/ssao-proxy.conf
