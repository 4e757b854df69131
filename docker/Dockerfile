# depthprior: the detection service as a slim, non-root, read-only-root-fs container.
#
#   docker build -f docker/Dockerfile -t depthprior .          # from the repo root
#   docker run --rm -p 8080:8080 --cpus 2 --memory 1g --read-only depthprior
#
# Stages: `builder` compiles the release binary (Cargo.lock, --locked); `runtime` (the default,
# last stage) is debian:bookworm-slim with only the binary and models/; `loadgen` is the
# load generator of docker/compose.yaml. The runtime stage has no RUN step, so
# it can also be assembled without a Rust image: docker/podman-smoke.sh replaces `builder` with
# a directory holding a host-built binary (`--build-context builder=DIR`) and the base with a
# debootstrap root filesystem (`--build-arg RUNTIME_IMAGE=...`).
ARG RUST_IMAGE=rust:1.95-slim-bookworm
ARG RUNTIME_IMAGE=debian:bookworm-slim

FROM ${RUST_IMAGE} AS builder
WORKDIR /src
COPY . .
# Strip the debug info that the release profile keeps (panic backtraces keep symbol names).
RUN cargo build --release --locked --bin depthprior \
    && mkdir -p /out \
    && objcopy --strip-debug target/release/depthprior /out/depthprior

# Load generator for docker/compose.yaml (not the default target): hey, curl, jq, the binary
# (for `depthprior synth` bodies) and docker/loadtest/run.sh.
FROM ${RUNTIME_IMAGE} AS loadgen
# Unpinned on purpose: whatever bookworm ships; this image never serves traffic.
# hadolint ignore=DL3008
RUN apt-get update \
    && apt-get install -y --no-install-recommends hey curl jq \
    && rm -rf /var/lib/apt/lists/*
COPY --from=builder /out/depthprior /usr/local/bin/depthprior
COPY docker/loadtest/run.sh /loadtest/docker/loadtest/run.sh
ENV DEPTHPRIOR_BIN=/usr/local/bin/depthprior
USER 10001:10001
WORKDIR /tmp
ENTRYPOINT ["/loadtest/docker/loadtest/run.sh"]

# The default (last) stage: the service.
FROM ${RUNTIME_IMAGE} AS runtime
LABEL org.opencontainers.image.title="depthprior" \
      org.opencontainers.image.description="RGB-D object detection service (depth-prior chamfer / boosted cascades)" \
      org.opencontainers.image.licenses="MIT OR Apache-2.0"
COPY --from=builder /out/depthprior /usr/local/bin/depthprior
# Baked-in models; mount a volume over /models to replace them (SIGHUP or
# POST /v1/models/reload re-reads the directory).
COPY models/ /models/
# The server writes nothing to disk (logs go to stdout/stderr, no request touches the
# filesystem), so the root filesystem can be read-only and no volume is needed.
# DEPTHPRIOR_WORKERS is unset on purpose: the default is std::thread::available_parallelism(),
# which on Linux follows the cgroup CPU quota (--cpus, limits.cpu), rounded up.
ENV DEPTHPRIOR_ADDR=0.0.0.0:8080 \
    DEPTHPRIOR_MODELS=/models \
    DEPTHPRIOR_LOG_FORMAT=json
# A numeric, non-root UID (no /etc/passwd entry needed; Kubernetes runAsNonRoot can verify it).
USER 10001:10001
WORKDIR /
EXPOSE 8080
# No HTTP client in the image: bash's /dev/tcp is enough for a liveness probe (HTTP/1.0, so
# the server closes the connection), on the port of DEPTHPRIOR_ADDR. Liveness never depends
# on load.
HEALTHCHECK --interval=10s --timeout=3s --start-period=30s --retries=3 \
    CMD ["bash", "-c", "exec 3<>/dev/tcp/127.0.0.1/${DEPTHPRIOR_ADDR##*:} && printf 'GET /health/live HTTP/1.0\\r\\nHost: localhost\\r\\n\\r\\n' >&3 && head -n 1 <&3 | grep -q ' 200 '"]
# SIGTERM: readiness false -> drain delay -> stop accepting -> in-flight requests finish -> exit 0.
STOPSIGNAL SIGTERM
# Exec form: depthprior is PID 1 and receives the signal itself.
ENTRYPOINT ["/usr/local/bin/depthprior"]
CMD ["serve"]
