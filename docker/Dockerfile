# syntax=docker/dockerfile:1
# mapfused image: a thin wrapper over tools/dev.sh, the same install + build path that CI tests.
# Build from the repo root: docker compose -f docker/compose.yaml up --build
FROM debian:12

WORKDIR /opt/mapfuse

# Packages in their own layer, so only a change to tools/dev.sh reinstalls them. curl: HEALTHCHECK.
COPY tools/dev.sh tools/dev.sh
RUN apt-get update \
 && DEBIAN_FRONTEND=noninteractive apt-get install -y --no-install-recommends curl \
 && bash tools/dev.sh deps \
 && rm -rf /var/lib/apt/lists/*

COPY . .
# The cache mount (BuildKit) keeps ccache between image builds.
RUN --mount=type=cache,target=/root/.cache/ccache bash tools/dev.sh build

RUN useradd --system --home-dir /data --shell /usr/sbin/nologin mapfuse \
 && mkdir -p /data && chown mapfuse:mapfuse /data
USER mapfuse
VOLUME /data
EXPOSE 8080
HEALTHCHECK --interval=30s --timeout=5s --start-period=30s --retries=3 \
  CMD curl -fsS -o /dev/null http://127.0.0.1:8080/healthz || exit 1
# Exec form: mapfused is PID 1 and receives SIGTERM itself. It must listen on 0.0.0.0 inside the
# container to be reachable through the published port, so bearer tokens are required (--auth on;
# create one with `mapfused token create`, README). compose.yaml publishes on the host's loopback only.
CMD ["/opt/mapfuse/build/server/mapfused", "--host", "0.0.0.0", "--port", "8080", "--db", "/data/mapfuse.db", \
     "--web-root", "/opt/mapfuse/web", "--auth", "on"]
