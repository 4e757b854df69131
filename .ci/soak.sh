#!/usr/bin/env bash
# Soak test: a live `depthprior serve` on 127.0.0.1 under a steady request rate for a bounded
# time. Measures the server's RSS growth after warm-up, errors, and the p99 drift (p99 of the
# first vs. the last third of the post-warm-up requests). Fails on any error or on RSS growth
# above SOAK_MAX_RSS_GROWTH_PCT (default 5). The summary goes to stdout and to
# $TARGET/soak/summary.json.
#
#   .ci/soak.sh              # 600 s (the documented soak)
#   .ci/soak.sh 60           # the CI run
#   SOAK_RATE=20 SOAK_MODELS=tests/data/models DEPTHPRIOR_BIN=target/release/depthprior .ci/soak.sh 300
#
# Client: python3 standard library only. Each request is a real detection (multipart PNG image
# + 16-bit PNG depth) on every model in SOAK_MODELS (default: the shipped models/).
set -euo pipefail
cd "$(dirname "$0")/.."

DURATION=${1:-${SOAK_SECS:-600}}
RATE=${SOAK_RATE:-10}
WARMUP=${SOAK_WARMUP_SECS:-$(( DURATION / 6 > 10 ? DURATION / 6 : 10 ))}
MODELS=${SOAK_MODELS:-models}
MAX_GROWTH=${SOAK_MAX_RSS_GROWTH_PCT:-5}
TARGET=$(cd "${CARGO_TARGET_DIR:-target}" 2>/dev/null && pwd || { mkdir -p target && cd target && pwd; })
if [ -z "${DEPTHPRIOR_BIN:-}" ]; then
    # The binary `cargo test --features ros2` built (same features: no recompile; see
    # .ci/schemathesis.sh).
    cargo test --quiet --features ros2 --no-run --test it
    BIN=$TARGET/debug/depthprior
else
    BIN=$DEPTHPRIOR_BIN
fi
OUT=$TARGET/soak
mkdir -p "$OUT"
LOG=$OUT/server.log

PORT=$(python3 -c 'import socket; s=socket.socket(); s.bind(("127.0.0.1", 0)); print(s.getsockname()[1])')
"$BIN" serve --models "$MODELS" --addr "127.0.0.1:$PORT" --workers 2 \
    --queue-wait-ms 2000 --log-format json >"$LOG" 2>&1 &
PID=$!
cleanup() {
    if kill -0 "$PID" 2>/dev/null; then
        kill -TERM "$PID" 2>/dev/null || true
        for _ in $(seq 50); do kill -0 "$PID" 2>/dev/null || break; sleep 0.2; done
        kill -KILL "$PID" 2>/dev/null || true
    fi
}
trap cleanup EXIT

python3 - "$PORT" "$PID" "$DURATION" "$RATE" "$WARMUP" "$MAX_GROWTH" "$OUT/summary.json" <<'PY'
import http.client, json, struct, sys, threading, time, zlib

port, pid, duration, rate, warmup, max_growth, out = sys.argv[1:]
port, pid = int(port), int(pid)
duration, rate, warmup, max_growth = float(duration), float(rate), float(warmup), float(max_growth)

def png(w, h, bit_depth, rows):
    def chunk(kind, data):
        return struct.pack(">I", len(data)) + kind + data + struct.pack(">I", zlib.crc32(kind + data))
    raw = b"".join(b"\x00" + r for r in rows)
    ihdr = struct.pack(">IIBBBBB", w, h, bit_depth, 0, 0, 0, 0)
    return b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", ihdr) + chunk(b"IDAT", zlib.compress(raw)) + chunk(b"IEND", b"")

W, H = 128, 96
image = png(W, H, 8, [bytes(200 if 40 <= x < 88 and 24 <= y < 72 else 40 for x in range(W)) for y in range(H)])
depth = png(W, H, 16, [b"".join(struct.pack(">H", 900 if 40 <= x < 88 and 24 <= y < 72 else 1600) for x in range(W)) for y in range(H)])
B = "soakboundary"
body = b"".join([
    f"--{B}\r\nContent-Disposition: form-data; name=\"image\"; filename=\"a.png\"\r\n\r\n".encode(), image, b"\r\n",
    f"--{B}\r\nContent-Disposition: form-data; name=\"depth\"; filename=\"d.png\"\r\n\r\n".encode(), depth, b"\r\n",
    f"--{B}\r\nContent-Disposition: form-data; name=\"fx\"\r\n\r\n300\r\n".encode(),
    f"--{B}--\r\n".encode(),
])
headers = {"Content-Type": f"multipart/form-data; boundary={B}", "Connection": "close"}

def rss_kib():
    with open(f"/proc/{pid}/status") as f:
        for line in f:
            if line.startswith("VmRSS:"):
                return int(line.split()[1])
    raise RuntimeError("no VmRSS")

def get(path):
    c = http.client.HTTPConnection("127.0.0.1", port, timeout=5)
    c.request("GET", path)
    r = c.getresponse()
    r.read()
    c.close()
    return r.status

t = time.time()
while True:
    try:
        if get("/health/ready") == 200:
            break
    except OSError:
        pass
    if time.time() - t > 60:
        sys.exit("soak: server not ready after 60 s")
    time.sleep(0.1)

lock = threading.Lock()
results = []  # (scheduled offset s, latency s, status or error)
rss = []      # (offset s, KiB)
t0 = time.monotonic()
total = int(duration * rate)
next_ticket = [0]

def worker():
    while True:
        with lock:
            i = next_ticket[0]
            next_ticket[0] += 1
        if i >= total:
            return
        due = t0 + i / rate
        delay = due - time.monotonic()
        if delay > 0:
            time.sleep(delay)
        start = time.monotonic()
        try:
            c = http.client.HTTPConnection("127.0.0.1", port, timeout=30)
            c.request("POST", "/v1/detect", body=body, headers=headers)
            r = c.getresponse()
            data = r.read()
            c.close()
            status = r.status
            if status == 200 and not json.loads(data).get("success"):
                status = "no success"
        except Exception as e:  # transport error
            status = f"{type(e).__name__}: {e}"
        with lock:
            results.append((i / rate, time.monotonic() - start, status))

threads = [threading.Thread(target=worker, daemon=True) for _ in range(8)]
for th in threads:
    th.start()
while any(th.is_alive() for th in threads):
    rss.append((time.monotonic() - t0, rss_kib()))
    time.sleep(1.0)
rss.append((time.monotonic() - t0, rss_kib()))
elapsed = time.monotonic() - t0

def pct(xs, p):
    xs = sorted(xs)
    return xs[min(len(xs) - 1, int(round(p / 100 * (len(xs) - 1))))] * 1e3 if xs else float("nan")

errors = [r for r in results if r[2] != 200]
post = sorted((r for r in results if r[0] >= warmup), key=lambda r: r[0])
third = max(1, len(post) // 3)
first, last = [r[1] for r in post[:third]], [r[1] for r in post[-third:]]
rss_warm = next((k for s, k in rss if s >= warmup), rss[-1][1])
rss_end = rss[-1][1]
rss_max = max(k for s, k in rss if s >= warmup) if any(s >= warmup for s, _ in rss) else rss_end
growth = 100.0 * (rss_end - rss_warm) / rss_warm
summary = {
    "duration_s": round(elapsed, 1), "rate_per_s": rate, "warmup_s": warmup,
    "requests": len(results), "achieved_rate_per_s": round(len(results) / elapsed, 2),
    "errors": len(errors), "error_examples": [str(e[2]) for e in errors[:5]],
    "rss_kib_at_start": rss[0][1], "rss_kib_after_warmup": rss_warm, "rss_kib_end": rss_end,
    "rss_kib_max_after_warmup": rss_max, "rss_growth_pct": round(growth, 2),
    "p50_ms": round(pct([r[1] for r in post], 50), 1), "p99_ms": round(pct([r[1] for r in post], 99), 1),
    "p99_first_third_ms": round(pct(first, 99), 1), "p99_last_third_ms": round(pct(last, 99), 1),
}
summary["p99_drift_pct"] = round(100.0 * (summary["p99_last_third_ms"] - summary["p99_first_third_ms"]) / summary["p99_first_third_ms"], 1)
with open(out, "w") as f:
    json.dump(summary, f, indent=2)
print("soak:", json.dumps(summary))
bad = []
if errors:
    bad.append(f"{len(errors)} errors")
if growth > max_growth:
    bad.append(f"RSS grew {growth:.1f} % after warm-up (limit {max_growth} %)")
if len(results) != total:
    bad.append(f"{len(results)} of {total} requests sent")
if bad:
    sys.exit("soak: FAILED: " + "; ".join(bad))
PY

# The server must shut down cleanly too.
kill -TERM "$PID"
for _ in $(seq 100); do kill -0 "$PID" 2>/dev/null || break; sleep 0.2; done
if kill -0 "$PID" 2>/dev/null; then
    echo "soak: server did not exit after SIGTERM" >&2
    exit 1
fi
wait "$PID"
echo "soak: ok (summary in $OUT/summary.json)"
