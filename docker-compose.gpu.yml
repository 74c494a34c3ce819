# GPU replica (NVIDIA EGL through libglvnd), Compose only: `docker stack` rejects profiles and device
# reservations, so this lives beside docker-compose.yml instead of in it. Needs the NVIDIA container toolkit.
#   docker compose -f docker-compose.yml -f docker-compose.gpu.yml --profile gpu up -d --build ssao-gpu
#   curl -s http://localhost:8001/readyz     "renderer" names the GPU; "llvmpipe" means no GPU reached it
# It extends the ssao service of docker-compose.yml (same settings, health check, grace period) and changes
# only what a GPU replica needs.

services:
  ssao-gpu:
    extends:
      file: docker-compose.yml
      service: ssao
    profiles: [gpu]
    image: ${SSAO_GPU_IMAGE:-ssao-service:0.1.0-gpu}
    build:
      context: .
      target: gpu
    environment:
      # One EGL context per worker on the one GPU; a frame takes milliseconds, so a few workers keep it busy.
      SSAO_WORKERS: "4"
      SSAO_QUEUE_SIZE: "32"
      SSAO_MESH_CACHE_BYTES: "2147483648"
      NVIDIA_VISIBLE_DEVICES: all
      NVIDIA_DRIVER_CAPABILITIES: graphics,compute,utility
    ports:
      - "8001:8000"
    deploy:
      replicas: 1
      resources:
        limits:
          cpus: "4"
          memory: 8G
        reservations:
          cpus: "1"
          memory: 1G
          devices:
            - driver: nvidia
              count: 1
              capabilities: [gpu]
