# docker compose -f docker/compose.yaml up --build -d   ->  mapfused on 127.0.0.1:8080
name: mapfuse
services:
  mapfused:
    build:
      context: ..
      dockerfile: docker/Dockerfile
    image: mapfuse/mapfused:dev
    ports:
      - "127.0.0.1:8080:8080"
    volumes:
      - mapfuse-data:/data
    restart: unless-stopped
    stop_signal: SIGTERM
    stop_grace_period: 30s

volumes:
  mapfuse-data:
