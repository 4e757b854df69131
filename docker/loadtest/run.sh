#!/usr/bin/env bash
# Bounded loopback load test of `depthprior serve` with realistic image + depth multipart bodies.
#
#   docker/loadtest/run.sh                 # builds the release binary, starts a server, runs, stops it
#   docker/loadtest/run.sh 20 http://127.0.0.1:8080   # against a running server (e.g. a container)
#
# Arguments: [SECONDS_PER_LEVEL (default 20)] [URL (default: a server this script starts)].
# hey prints a p95 from 20 answers and a p99 from 100 answers in a level: at ~1 s per
# detection, give p99 levels 100 s or more.
# Environment:
#   LOADTEST_LEVELS   concurrency levels (default "1 2 4 8"; the overload level is added if missing)
#   LOADTEST_WORKERS  worker threads behind URL (default: depthprior_pool_threads of /metrics)
#   LOADTEST_PID      PID whose RSS is sampled when URL is given (e.g. a container's PID 1)
#   LOADTEST_PROFILE  sequential requests whose `timing_ms` stages are summarised (default 8)
#   DEPTHPRIOR_BIN    binary used for `synth` (and `serve`); default: cargo build --release
#   LOADTEST_SERVE_ARGS extra `serve` flags for the server this script starts
#
# What it does, all bounded: `depthprior synth` makes 640x480 RGB + 16-bit depth PNG frames; one
# multipart body (image, depth, params) is sent by `hey -z SECONDS` at each level; a prober
# (curl, one extra connection) checks that the overload level (16 clients per worker, each
# request asking for the full window search, `search=windows`) sheds with 503s, and that each
# 503 the prober gets carries
# Retry-After; RSS is sampled every 0.2 s (peak during each level, then after); /metrics deltas
# give the server-side mean queue wait, decode and detect time per level; finally
# LOADTEST_PROFILE sequential requests give the median of each `timing_ms` stage. The target
# must be a loopback address. Needs hey, curl and jq (Debian packages).
set -euo pipefail
cd "$(dirname "$0")/../.."
secs=${1:-20}
url=${2:-}
levels=${LOADTEST_LEVELS:-1 2 4 8}
profile_n=${LOADTEST_PROFILE:-8}
for tool in hey curl jq; do
  command -v "$tool" >/dev/null || { echo "run.sh: $tool is not installed (apt-get install hey curl jq)" >&2; exit 1; }
done
if [ -n "$url" ]; then
  host=$(sed -E 's#^[a-z]+://(\[[^]]*\]|[^/:]*).*#\1#' <<<"$url")
  if ! [[ $host =~ ^(127\.[0-9]+\.[0-9]+\.[0-9]+|localhost|\[::1\])$ ]]; then
    echo "run.sh: refusing non-loopback target $host (this load test aims at 127.0.0.1 only)" >&2
    exit 2
  fi
  url=${url%/}
fi

work=$(mktemp -d)
pid=${LOADTEST_PID:-}
own_pid=
cleanup() {
  [ -n "${sampler:-}" ] && kill "$sampler" 2>/dev/null || true
  [ -n "${prober:-}" ] && kill "$prober" 2>/dev/null || true
  [ -n "$own_pid" ] && kill "$own_pid" 2>/dev/null || true
  rm -rf "$work"
}
trap cleanup EXIT

bin=${DEPTHPRIOR_BIN:-}
if [ -z "$bin" ]; then
  cargo build --release -q --bin depthprior
  bin=${CARGO_TARGET_DIR:-target}/release/depthprior
fi
"$bin" synth --out "$work/ds" --frames 4 --seed 7 >/dev/null
b=depthpriorloadtestboundary
body() { # body FRAME OUT [PARAMS]: a multipart body like a robot's camera client sends
  local params=${3:-'{"fx":525,"fy":525,"cx":319.5,"cy":239.5}'}
  {
    printf -- "--%s\r\nContent-Disposition: form-data; name=\"image\"; filename=\"rgb.png\"\r\nContent-Type: image/png\r\n\r\n" $b
    cat "$work/ds/rgb/$1.png"
    printf -- "\r\n--%s\r\nContent-Disposition: form-data; name=\"depth\"; filename=\"depth.png\"\r\nContent-Type: image/png\r\n\r\n" $b
    cat "$work/ds/depth/$1.png"
    printf -- "\r\n--%s\r\nContent-Disposition: form-data; name=\"params\"\r\n\r\n%s\r\n--%s--\r\n" $b "$params" $b
  } >"$2"
}
for i in 0 1 2 3; do body "synth0000$i" "$work/body$i"; done
# The overload level's body asks for the full window search (about half a second per frame on
# one thread, against about 15 ms for the default search): a detection that short never
# makes the few requests admitted per worker (`max_uploads`) wait out the queue wait, so
# with the default body a fast machine is never overloaded and nothing is shed.
body synth00000 "$work/heavy" '{"fx":525,"fy":525,"cx":319.5,"cy":239.5,"search":"windows"}'
ctype="multipart/form-data; boundary=$b"

if [ -z "$url" ]; then
  port=$(python3 -c 'import socket; s=socket.socket(); s.bind(("127.0.0.1", 0)); print(s.getsockname()[1])' 2>/dev/null || echo $((20000 + RANDOM % 20000)))
  # shellcheck disable=SC2086 # LOADTEST_SERVE_ARGS is a list of flags
  "$bin" serve --models models --addr "127.0.0.1:$port" --log-format json ${LOADTEST_SERVE_ARGS:-} >"$work/server.log" 2>&1 &
  own_pid=$!
  pid=$own_pid
  url=http://127.0.0.1:$port
fi
for _ in $(seq 1 300); do
  curl -sf "$url/health/ready" >/dev/null 2>&1 && break
  sleep 0.2
done
curl -sf "$url/health/ready" >/dev/null || { echo "run.sh: $url not ready after 60 s" >&2; exit 1; }

metric() { # metric TEXT NAME: sum of a metric's samples (all label sets)
  awk -v n="$2" '$1 == n || index($1, n "{") == 1 {s += $2} END {printf "%.6f", s}' <<<"$1"
}
rss_kb() { [ -n "$pid" ] && awk '/VmRSS/ {print $2}' "/proc/$pid/status" 2>/dev/null || echo 0; }
mb() { if [ -n "$pid" ]; then awk -v k="$1" 'BEGIN {printf "%.1f MB", k / 1024}'; else printf 'n/a'; fi; }
m0=$(curl -sf "$url/metrics")
# Behind a balancer /metrics is one replica's (so are the server means printed per level):
# set LOADTEST_WORKERS to replicas x workers.
workers=${LOADTEST_WORKERS:-$(awk '$1 == "depthprior_pool_threads" {print $2}' <<<"$m0")}
overload=$((16 * workers))
case " $levels " in *" $overload "*) ;; *) levels="$levels $overload" ;; esac

echo "target: $url, pool threads (workers): $workers, ${secs} s per level, levels: $levels"
echo "body: $(stat -c %s "$work/body0") bytes (640x480 RGB PNG + 16-bit depth PNG + params), synth seed 7 frame 0"
echo "load average: $(cut -d' ' -f1-3 /proc/loadavg)"
echo "RSS before: $(mb "$(rss_kb)")"
printf '%-4s %7s %6s %9s %9s %9s  %-26s %-10s %s\n' c req/s 200/s p50_ms p95_ms p99_ms statuses transport "RSS peak; server means: queue/decode/detect ms"
bad=0
for c in $levels; do
  # RSS sampler: the peak over the level.
  echo 0 >"$work/peak"
  ( peak=0; while :; do r=$(rss_kb); [ "$r" -gt "$peak" ] && { peak=$r; echo "$peak" >"$work/peak"; }; sleep 0.2; done ) &
  sampler=$!
  if [ "$c" -ge "$overload" ]; then
    # Prober: one extra client, one request at a time, recording each status and Retry-After.
    : >"$work/probe"
    ( end=$((SECONDS + secs - 1)); while [ $SECONDS -lt $end ]; do
        curl -s -o /dev/null -D - -m 30 -H "content-type: $ctype" --data-binary "@$work/heavy" "$url/v1/detect" \
          | awk '{sub(/\r$/, "")} NR == 1 {s = $2} tolower($1) == "retry-after:" {ra = $2} END {print s, (ra == "" ? "-" : ra)}' >>"$work/probe" || true
      done ) &
    prober=$!
  fi
  mb0=$(curl -sf "$url/metrics")
  load=$work/body0
  [ "$c" -ge "$overload" ] && load=$work/heavy
  out=$(timeout $((secs + 60)) hey -z "${secs}s" -c "$c" -t 30 -m POST -T "$ctype" -D "$load" "$url/v1/detect")
  mb1=$(curl -sf "$url/metrics")
  [ -n "${prober:-}" ] && { wait "$prober" || true; prober=; }
  kill "$sampler" 2>/dev/null || true; wait "$sampler" 2>/dev/null || true; sampler=
  rps=$(awk '/Requests\/sec/ {printf "%.2f", $2}' <<<"$out")
  p() { awk -v q="$1%" '$1 == q && $2 == "in" {printf "%.0f", $3 * 1000; f = 1} END {if (!f) printf "-"}' <<<"$out"; }
  st=$(awk '/Status code distribution/ {f=1; next} f && /\[/ {gsub(/[\[\]]/, ""); printf "%s×%s ", $1, $2} /Error distribution/ {f=0}' <<<"$out")
  errs=$(awk '/Error distribution/ {f=1; next} f && /\[/ {gsub(/[\[\]]/, ""); n += $1} END {print n + 0}' <<<"$out")
  mean() { # mean HISTOGRAM: server-side mean over this level, ms
    awk -v s0="$(metric "$mb0" "${1}_sum")" -v s1="$(metric "$mb1" "${1}_sum")" \
        -v n0="$(metric "$mb0" "${1}_count")" -v n1="$(metric "$mb1" "${1}_count")" \
        'BEGIN {if (n1 > n0) printf "%.0f", (s1 - s0) / (n1 - n0) * 1000; else printf "-"}'
  }
  srv="$(mean depthprior_queue_wait_seconds)/$(mean depthprior_decode_seconds)/$(mean depthprior_detect_seconds)"
  ok=$(awk -v s="$secs" '/Status code distribution/ {f=1; next} f && /\[200\]/ {printf "%.2f", $2 / s; d = 1} /Error distribution/ {f=0} END {if (!d) printf "0"}' <<<"$out")
  printf '%-4s %7s %6s %9s %9s %9s  %-26s %-10s %s; %s\n' "$c" "$rps" "$ok" "$(p 50)" "$(p 95)" "$(p 99)" "${st% }" "$errs" "$(mb "$(cat "$work/peak")")" "$srv"
  [ "$errs" = 0 ] || { bad=1; awk '/Error distribution/ {f=1; next} f && NF' <<<"$out" | head -5; }
  other5xx=$(awk '/Status code distribution/ {f=1; next} f && /\[/ {gsub(/[\[\]]/, ""); if ($1 >= 500 && $1 != 503) n += $2} /Error distribution/ {f=0} END {print n + 0}' <<<"$out")
  [ "$other5xx" = 0 ] || { bad=1; echo "  $other5xx responses with a 5xx other than 503"; }
  if [ -s "$work/probe" ] 2>/dev/null && [ "$c" -ge "$overload" ]; then
    n503=$(awk '$1 == 503' "$work/probe" | wc -l)
    n503ra=$(awk '$1 == 503 && $2 != "-"' "$work/probe" | wc -l)
    echo "  overload prober: $(wc -l <"$work/probe") requests, statuses: $(cut -d' ' -f1 "$work/probe" | sort | uniq -c | awk '{printf "%s×%s ", $2, $1}'); 503 with Retry-After: $n503ra of $n503 (values: $(awk '$1 == 503 {print $2}' "$work/probe" | sort -u | tr '\n' ' '))"
    # The level must shed (503s to hey's clients or to the prober), and every 503 the prober
    # saw must carry Retry-After (hey does not report headers).
    hey503=$(awk '/Status code distribution/ {f=1; next} f && /\[503\]/ {n = $2} /Error distribution/ {f=0} END {print n + 0}' <<<"$out")
    { [ $((n503 + hey503)) -gt 0 ] && [ "$n503" = "$n503ra" ]; } || { bad=1; echo "  FAIL: the overload level must answer 503 with Retry-After"; }
  fi
  sleep 1
  echo "     RSS after c=$c: $(mb "$(rss_kb)")"
done

# Where the time goes: sequential requests (no contention), median of each timing_ms stage.
for i in $(seq 0 $((profile_n - 1))); do
  curl -sf -H "content-type: $ctype" --data-binary "@$work/body$((i % 4))" "$url/v1/detect" \
    | jq -r '.timing_ms | [.queue, .decode, .features, .search, .nms, .total] | @tsv'
done >"$work/timing"
median() { cut -f"$1" "$work/timing" | sort -g | awk '{a[NR] = $1} END {m = (NR % 2) ? a[(NR + 1) / 2] : (a[NR / 2] + a[NR / 2 + 1]) / 2; printf "%.1f", m}'; }
echo "stages, median of $profile_n sequential requests over 4 frames (ms): queue $(median 1), decode $(median 2), features $(median 3), search $(median 4), nms $(median 5), total $(median 6)"
echo "RSS after: $(mb "$(rss_kb)")"

if [ -n "$own_pid" ]; then
  kill -TERM "$own_pid"
  if wait "$own_pid"; then echo "server exited 0 after SIGTERM"; else echo "server exit status $? after SIGTERM"; bad=1; fi
  own_pid=
fi
if [ "$bad" = 0 ]; then
  echo "loadtest: ok (no transport errors, no 5xx other than 503, overload shed with 503 + Retry-After)"
else
  echo "loadtest: FAILED"
  exit 1
fi
