#!/usr/bin/env bash
# Bounded loopback load test of `depthprior serve` with realistic image + depth multipart bodies.
# Usage: docker/loadtest/run.sh [SECONDS_PER_LEVEL] [URL]
#   With no URL it builds the release binary, starts a server on 127.0.0.1 with models/, runs
#   the levels, and stops the server by PID. Targets 127.0.0.1 only. Needs `hey` (Debian).
set -euo pipefail
cd "$(dirname "$0")/../.."
secs=${1:-10}
url=${2:-}
command -v hey >/dev/null || { echo "hey is not installed (apt-get install hey)" >&2; exit 1; }
work=$(mktemp -d)
trap 'rm -rf "$work"; [ -n "${pid:-}" ] && kill "$pid" 2>/dev/null || true' EXIT
cargo build --release -q
bin=target/release/depthprior
"$bin" synth --out "$work/ds" --frames 1 --seed 7 >/dev/null
b=depthpriorloadtestboundary
{
  printf -- "--%s\r\nContent-Disposition: form-data; name=\"image\"; filename=\"rgb.png\"\r\nContent-Type: image/png\r\n\r\n" $b
  cat "$work/ds/rgb/synth00000.png"
  printf -- "\r\n--%s\r\nContent-Disposition: form-data; name=\"depth\"; filename=\"depth.png\"\r\nContent-Type: image/png\r\n\r\n" $b
  cat "$work/ds/depth/synth00000.png"
  printf -- "\r\n--%s\r\nContent-Disposition: form-data; name=\"params\"\r\n\r\n{\"fx\":525,\"fy\":525,\"cx\":319.5,\"cy\":239.5}\r\n--%s--\r\n" $b $b
} > "$work/body"
workers=$(nproc)
if [ -z "$url" ]; then
  port=$((20000 + RANDOM % 20000))
  "$bin" serve --models models --addr 127.0.0.1:$port --workers "$workers" --log-format json >"$work/server.log" 2>&1 &
  pid=$!
  url=http://127.0.0.1:$port
  for _ in $(seq 1 300); do
    curl -sf "$url/health/ready" >/dev/null 2>&1 && break
    sleep 0.2
  done
fi
rss() { [ -n "${pid:-}" ] && awk '/VmRSS/ {print $2 " kB"}' /proc/$pid/status || echo "n/a"; }
echo "body: $(stat -c %s "$work/body") bytes (640x480 PNG + 16-bit depth PNG); workers: $workers"
echo "RSS before: $(rss)"
printf '%-12s %8s %9s %9s %9s  %s\n' concurrency req/s p50_ms p95_ms p99_ms statuses
for c in 1 $workers $((2 * workers)) $((4 * workers)); do
  out=$(hey -z "${secs}s" -c "$c" -m POST -T "multipart/form-data; boundary=$b" -D "$work/body" "$url/v1/detect")
  rps=$(awk '/Requests\/sec/ {print $2}' <<<"$out")
  p() { awk -v q="$1%" '$1 == q && $2 == "in" {printf "%.1f", $3 * 1000}' <<<"$out"; }
  st=$(awk '/Status code distribution/ {f=1; next} f && /\[/ {gsub(/[\[\]]/, ""); printf "%s:%s ", $1, $2} /Error distribution/ {f=0}' <<<"$out")
  err=$(awk '/Error distribution/ {f=1; next} f && NF {print}' <<<"$out" | head -3)
  printf '%-12s %8s %9s %9s %9s  %s %s\n' "$c" "$rps" "$(p 50)" "$(p 95)" "$(p 99)" "$st" "${err:+transport errors: $err}"
  echo "RSS during/after c=$c: $(rss)"
done
if [ -n "${pid:-}" ]; then
  kill -TERM "$pid"
  wait "$pid" && echo "server exited 0 after SIGTERM" || echo "server exit status $?"
  pid=
fi
