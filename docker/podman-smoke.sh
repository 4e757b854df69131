#!/usr/bin/env bash
# Container smoke test without Docker and without any image registry: podman + runc (Debian).
#
#   sudo docker/podman-smoke.sh [SECONDS_PER_LOAD_LEVEL]      # default 20; run as root
#
# Needs: podman, runc, debootstrap (apt-get install podman runc debootstrap), hey, curl, jq,
# cargo, and network access to a Debian mirror (DEBOOTSTRAP_MIRROR, default deb.debian.org)
# for the first run only. Rootful podman: rootless would also need subuid/subgid ranges.
#
# 1. Builds the release binary on the host (cargo build --release --locked).
# 2. Makes the base image with no registry: debootstrap --variant=minbase bookworm, trimmed,
#    `podman import`ed as localhost/debian-debootstrap:bookworm-slim (cached between runs).
# 3. Builds docker/Dockerfile's `runtime` stage, the same stage `docker build` produces, with
#    the `builder` stage replaced by a directory holding the host-built binary
#    (--build-context builder=DIR) and the base by the imported image (--build-arg).
# 4. Runs it like production: --cpus 1 --memory 1g --read-only (no tmpfs either) --user 10001
#    --cap-drop ALL,
#    --network host on a free 127.0.0.1 port; checks the user, the read-only root, the worker
#    count that follows the CPU limit, the image's HEALTHCHECK, /health/ready, and that the
#    image's own models (models/, built from real Kinect frames) all load and answer a
#    detection request with a well-formed response (its shape and timing, not a particular
#    detection: a synthetic frame need not score with real-data models).
# 4b. One detection: a second container of the same image, with the same limits, serves the
#    synthetic-scene fixture model (tests/data/models/square.chamfer.json, bind-mounted
#    read-only) on another port; a `depthprior synth` frame must give at least one box.
# 5. Runs docker/loadtest/run.sh against it (127.0.0.1 only, bounded, RSS of the container's
#    PID 1).
#    --ulimit: podman raises nofile / nproc to the maximum by default, which fails ("error
#    setting rlimit ... operation not permitted") where root lacks CAP_SYS_RESOURCE, as in
#    this sandbox; explicit limits below the hard ones work everywhere.
#    Without systemd, podman logs "unable to get systemd connection to start healthchecks":
#    it cannot schedule the periodic HEALTHCHECK, so this script runs it with
#    `podman healthcheck run`.
# 6. Graceful stop: a detection is in flight when `podman stop` sends SIGTERM; it must get its
#    200, the container must exit 0 and its log must show the drain.
set -euo pipefail
cd "$(dirname "$0")/.."
secs=${1:-20}
RUNTIME=${PODMAN_RUNTIME:-runc}
BASE=localhost/debian-debootstrap:bookworm-slim
IMAGE=localhost/depthprior:smoke
NAME=depthprior-smoke-$$
MIRROR=${DEBOOTSTRAP_MIRROR:-http://deb.debian.org/debian}
TARGET=$(mkdir -p "${CARGO_TARGET_DIR:-target}" && cd "${CARGO_TARGET_DIR:-target}" && pwd)
WORK=$TARGET/podman-smoke
t0=$SECONDS
step() { echo "== [$((SECONDS - t0)) s] $*"; }
fail() { echo "podman-smoke: FAIL: $*" >&2; exit 1; }

[ "$(id -u)" = 0 ] || fail "run as root (rootful podman)"
for tool in podman "$RUNTIME" debootstrap cargo hey curl jq; do
  command -v "$tool" >/dev/null || fail "$tool is not installed (apt-get install podman runc debootstrap hey curl jq)"
done
P=(podman --runtime "$RUNTIME")

cleanup() {
  for c in "$NAME" "$NAME-fixture"; do
    if "${P[@]}" container exists "$c" 2>/dev/null; then
      "${P[@]}" rm -f -t 5 "$c" >/dev/null 2>&1 || true
    fi
  done
  [ -n "${client:-}" ] && kill "$client" 2>/dev/null || true
}
trap cleanup EXIT

step "release binary (host)"
cargo build --release --locked --quiet --bin depthprior
BIN=$TARGET/release/depthprior
mkdir -p "$WORK/builder/out"
objcopy --strip-debug "$BIN" "$WORK/builder/out/depthprior"
echo "binary: $(stat -c %s "$WORK/builder/out/depthprior") bytes stripped; needs: $(ldd "$BIN" | awk '{print $1}' | tr '\n' ' ')"

if "${P[@]}" image exists "$BASE"; then
  step "base image $BASE (cached)"
else
  step "base image: debootstrap --variant=minbase bookworm from $MIRROR"
  rm -rf "$WORK/rootfs"
  debootstrap --variant=minbase bookworm "$WORK/rootfs" "$MIRROR" >"$WORK/debootstrap.log" 2>&1 \
    || { tail -20 "$WORK/debootstrap.log"; fail "debootstrap"; }
  # Trim like the slim images: no package caches, lists, docs, man pages or locales.
  rm -rf "$WORK/rootfs"/var/cache/apt/archives/*.deb "$WORK/rootfs"/var/lib/apt/lists/* \
    "$WORK/rootfs"/usr/share/doc/* "$WORK/rootfs"/usr/share/man/* "$WORK/rootfs"/usr/share/locale/* \
    "$WORK/rootfs"/var/log/*.log "$WORK/rootfs"/var/cache/debconf/*-old
  tar -C "$WORK/rootfs" --numeric-owner -c . \
    | "${P[@]}" import -q --change 'CMD ["bash"]' - "$BASE" >/dev/null
  rm -rf "$WORK/rootfs"
fi
echo "base: $("${P[@]}" image inspect -f '{{.Size}}' "$BASE") bytes"

step "podman build -f docker/Dockerfile --target runtime"
"${P[@]}" build --format docker -f docker/Dockerfile --target runtime \
  --build-arg RUNTIME_IMAGE="$BASE" --build-context builder="$WORK/builder" \
  -t "$IMAGE" . >"$WORK/build.log" 2>&1 || { cat "$WORK/build.log"; fail "podman build"; }
echo "image: $("${P[@]}" image inspect -f '{{.Size}}' "$IMAGE") bytes; user $("${P[@]}" image inspect -f '{{.Config.User}}' "$IMAGE"); stop signal $("${P[@]}" image inspect -f '{{.Config.StopSignal}}' "$IMAGE"); healthcheck: $("${P[@]}" image inspect -f '{{if .Config.Healthcheck}}yes{{else}}NO{{end}}' "$IMAGE")"

free_port() { python3 -c 'import socket; s=socket.socket(); s.bind(("127.0.0.1", 0)); print(s.getsockname()[1])'; }
# run_container NAME PORT [EXTRA podman run ARGS...]: the production flags, detached.
run_container() {
  local name=$1 port=$2
  shift 2
  "${P[@]}" run -d --name "$name" --cpus 1 --memory 1g --read-only --read-only-tmpfs=false --user 10001:10001 \
    --cap-drop ALL --security-opt no-new-privileges --network host \
    --ulimit nofile=16384:16384 --ulimit nproc=4096:4096 \
    -e DEPTHPRIOR_ADDR="127.0.0.1:$port" -e DEPTHPRIOR_DRAIN_DELAY_MS=1000 "$@" "$IMAGE" >/dev/null
}
# wait_ready NAME URL: until /health/ready answers 200 (60 s at most, fails if the container exits).
wait_ready() {
  local name=$1 url=$2 start=$SECONDS
  for _ in $(seq 1 300); do
    curl -sf "$url/health/ready" >/dev/null 2>&1 && break
    [ "$("${P[@]}" inspect -f '{{.State.Running}}' "$name")" = true ] || { "${P[@]}" logs "$name"; fail "$name exited"; }
    sleep 0.2
  done
  curl -sf "$url/health/ready" >/dev/null || { "${P[@]}" logs "$name"; fail "$name not ready after 60 s"; }
  echo "ready after ~$((SECONDS - start)) s: $(curl -s "$url/health/ready")"
}
# detect URL OUT: one /v1/detect request with the smoke frame, JSON into OUT.
detect() {
  curl -sf -F image=@"$WORK/ds/rgb/synth00000.png" -F depth=@"$WORK/ds/depth/synth00000.png" \
    -F fx=525 -F fy=525 -F cx=319.5 -F cy=239.5 -F search=windows "$1/v1/detect" >"$2" || fail "detection request to $1"
}
# The smoke frame: synth seed 13, frame 0 (the README's synthetic frame).
"$BIN" synth --out "$WORK/ds" --frames 1 --seed 13 --force >/dev/null 2>&1

PORT=$(free_port)
URL=http://127.0.0.1:$PORT
step "run: --cpus 1 --memory 1g --read-only --user 10001:10001 --cap-drop ALL --network host, $URL"
run_container "$NAME" "$PORT"
wait_ready "$NAME" "$URL"

uid=$("${P[@]}" exec "$NAME" id -u)
[ "$uid" = 10001 ] || fail "runs as uid $uid"
if "${P[@]}" exec "$NAME" touch /probe 2>/dev/null; then fail "root filesystem is writable"; fi
if "${P[@]}" exec "$NAME" touch /tmp/probe 2>/dev/null; then fail "/tmp is writable"; fi
workers=$(curl -s "$URL/metrics" | awk '$1 == "depthprior_pool_threads" {print $2}')
[ "$workers" = 1 ] || fail "expected 1 worker under --cpus 1, got $workers"
echo "uid $uid; root filesystem and /tmp read-only; pool threads under --cpus 1: $workers (DEPTHPRIOR_WORKERS unset)"
"${P[@]}" healthcheck run "$NAME" >/dev/null || fail "the image's HEALTHCHECK failed"
echo "HEALTHCHECK (podman healthcheck run): healthy"
echo "KServe v2: /v2/health/live $(curl -s -o /dev/null -w '%{http_code}' "$URL/v2/health/live"), /v2/health/ready $(curl -s -o /dev/null -w '%{http_code}' "$URL/v2/health/ready")"

step "the image's own models (/models): all load and answer a well-formed detection"
# Shape and timing only: these models were fitted to real Kinect frames, so a synthetic frame
# may well give no box at the default min_score.
shipped=$(find models -maxdepth 1 \( -name '*.chamfer.json' -o -name '*.boost.json' -o -name '*.shape.json' \) | wc -l)
detect "$URL" "$WORK/detect-shipped.json"
jq -e --argjson n "$shipped" '
  def num: type == "number" and . >= 0;
  .success == true and (.request_id | type == "string")
  and (.models | length) == $n and all(.models[]; (.name | type == "string") and (.version | type == "string"))
  and .image == {"width": 640, "height": 480}
  and (.detections | type == "array")
  and all(.detections[]; (.class | type == "string") and (.score | num) and .score <= 1
        and .bbox.x0 >= 0 and .bbox.x0 < .bbox.x1 and .bbox.x1 <= 640
        and .bbox.y0 >= 0 and .bbox.y0 < .bbox.y1 and .bbox.y1 <= 480)
  and all(.timing_ms | (.queue, .decode, .features, .search, .nms); num)
  and .timing_ms.total > 0
  and .timing_ms.total >= .timing_ms.queue + .timing_ms.decode + .timing_ms.features + .timing_ms.search + .timing_ms.nms
' "$WORK/detect-shipped.json" >/dev/null || { cat "$WORK/detect-shipped.json"; fail "malformed detection response from the shipped models"; }
jq -r '"models: \(.models | length) (\([.models[].name] | join(" "))); detections: \(.detections | length)\(if (.detections | length) > 0 then ", best: \(.detections[0].class) \(.detections[0].score * 1000 | round / 1000)" else "" end); timing_ms: total \(.timing_ms.total | round), search \(.timing_ms.search | round), features \(.timing_ms.features | round), decode \(.timing_ms.decode | round)"' "$WORK/detect-shipped.json"

FIXTURE=$NAME-fixture
FPORT=$(free_port)
FURL=http://127.0.0.1:$FPORT
step "one detection: fixture model tests/data/models (second container, read-only bind mount), $FURL"
# A world-readable copy, so UID 10001 can read it whatever the checkout's umask.
rm -rf "$WORK/fixture-models"
mkdir -p "$WORK/fixture-models"
cp tests/data/models/*.json "$WORK/fixture-models/"
chmod 755 "$WORK/fixture-models"
chmod 644 "$WORK/fixture-models"/*.json
run_container "$FIXTURE" "$FPORT" -v "$WORK/fixture-models:/fixture-models:ro" -e DEPTHPRIOR_MODELS=/fixture-models
wait_ready "$FIXTURE" "$FURL"
detect "$FURL" "$WORK/detect.json"
jq -e '.success == true and ([.models[].name] == ["square"]) and (.detections | length) > 0
       and .detections[0].model == "square" and .detections[0].score >= 0.3' "$WORK/detect.json" >/dev/null \
  || { cat "$WORK/detect.json"; fail "no detection from the fixture model"; }
jq -r '"detections: \(.detections | length), best: \(.detections[0].class) \(.detections[0].score * 1000 | round / 1000) at \(.detections[0].bbox | [.x0, .y0, .x1, .y1]), timing_ms: total \(.timing_ms.total | round), search \(.timing_ms.search | round)"' "$WORK/detect.json"
"${P[@]}" stop -t 10 "$FIXTURE" >/dev/null
fcode=$("${P[@]}" inspect -f '{{.State.ExitCode}}' "$FIXTURE")
[ "$fcode" = 0 ] || { "${P[@]}" logs "$FIXTURE" | tail -20; fail "fixture container exit code $fcode"; }
"${P[@]}" rm "$FIXTURE" >/dev/null
echo "fixture container stopped, exit code 0"

step "load test (docker/loadtest/run.sh $secs $URL)"
LOADTEST_PID=$("${P[@]}" inspect -f '{{.State.Pid}}' "$NAME") DEPTHPRIOR_BIN=$BIN \
  LOADTEST_LEVELS=${LOADTEST_LEVELS:-1 2 4} docker/loadtest/run.sh "$secs" "$URL"
mem=$(cat "/sys/fs/cgroup/memory/libpod_parent/libpod-$("${P[@]}" inspect -f '{{.Id}}' "$NAME")/memory.max_usage_in_bytes" 2>/dev/null \
  || cat "/sys/fs/cgroup/machine.slice/libpod-$("${P[@]}" inspect -f '{{.Id}}' "$NAME").scope/memory.peak" 2>/dev/null || echo "")
[ -n "$mem" ] && echo "container memory cgroup peak: $(awk -v b="$mem" 'BEGIN {printf "%.1f MB", b / 1048576}') (limit 1024 MB)"

step "graceful stop: podman stop with a detection in flight"
curl -s -o "$WORK/inflight.json" -w '%{http_code}' -F image=@"$WORK/ds/rgb/synth00000.png" \
  -F depth=@"$WORK/ds/depth/synth00000.png" "$URL/v1/detect" >"$WORK/inflight.status" &
client=$!
sleep 0.3
stop0=$(date +%s.%N)
"${P[@]}" stop -t 30 "$NAME" >/dev/null
stop1=$(date +%s.%N)
wait "$client" || true
client=
code=$("${P[@]}" inspect -f '{{.State.ExitCode}}' "$NAME")
inflight=$(cat "$WORK/inflight.status")
"${P[@]}" logs "$NAME" >"$WORK/container.log" 2>&1
echo "podman stop took $(awk -v a="$stop0" -v b="$stop1" 'BEGIN {printf "%.1f", b - a}') s; exit code $code; in-flight request: HTTP $inflight"
grep '^{' "$WORK/container.log" \
  | jq -r 'select(.fields.message | test("SIGTERM|shutdown")) | "\(.timestamp)  \(.fields.message)"'
[ "$code" = 0 ] || { tail -20 "$WORK/container.log"; fail "exit code $code after SIGTERM"; }
[ "$inflight" = 200 ] || fail "the in-flight request got HTTP $inflight during shutdown"
grep -q 'SIGTERM received' "$WORK/container.log" || fail "no 'SIGTERM received' in the log"
echo "podman-smoke: ok in $((SECONDS - t0)) s"
