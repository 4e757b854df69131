#!/usr/bin/env bash
# Contract test: schemathesis (PyPI, pinned) with all checks (enabled in .ci/schemathesis.toml;
# `--checks all` on the command line would override its documented per-route narrowings; one
# hook, .ci/schemathesis_hooks.py, drops a known multipart false positive) against a live `depthprior serve`
# on 127.0.0.1, reading the server's own /openapi.json. Bounded in time; stops the server by
# PID and checks that it shut down cleanly (exit 0).
#
#   .ci/schemathesis.sh            # from the repo root or anywhere
#   ST_MAX_EXAMPLES=200 .ci/schemathesis.sh
#   ST_MAX_TIME=300 .ci/schemathesis.sh    # a longer fuzzing phase (default 90 s)
#   ST_HOOKS=/path/hooks.py .ci/schemathesis.sh   # other hooks (default .ci/schemathesis_hooks.py)
set -euo pipefail
cd "$(dirname "$0")/.."
ROOT=$(pwd)

ST_VERSION=4.32.5
TARGET=$(cd "${CARGO_TARGET_DIR:-target}" 2>/dev/null && pwd || { mkdir -p target && cd target && pwd; })
VENV=${SCHEMATHESIS_VENV:-$TARGET/schemathesis-venv}
MAX_EXAMPLES=${ST_MAX_EXAMPLES:-30}
MAX_TIME=${ST_MAX_TIME:-90}
SEED=${ST_SEED:-1}

if ! "$VENV/bin/schemathesis" --version 2>/dev/null | grep -q "$ST_VERSION"; then
    echo "schemathesis.sh: installing schemathesis $ST_VERSION into $VENV"
    python3 -m venv "$VENV"
    timeout 600 "$VENV/bin/pip" install --quiet --disable-pip-version-check "schemathesis==$ST_VERSION"
fi

# The binary the integration tests use: `cargo test --features ros2` has built it already,
# with the same features, so nothing recompiles (a plain `cargo build` would: without the
# dev-dependencies, tract-onnx's features differ and it is rebuilt, 10 min in CI).
cargo test --quiet --features ros2 --no-run --test it
BIN=$TARGET/debug/depthprior

# The contract check is about the API, not the models: the small fixture model keeps every
# request fast and the run deterministic (the shipped models are loaded by the tests and the
# load test).
MODELS=tests/data/models

PORT=${ST_PORT:-$(python3 -c 'import socket; s=socket.socket(); s.bind(("127.0.0.1", 0)); print(s.getsockname()[1])')}
BASE=http://127.0.0.1:$PORT
LOG=$(mktemp -t depthprior-schemathesis.XXXXXX.log)

"$BIN" serve --models "$MODELS" --addr "127.0.0.1:$PORT" --workers 2 \
    --max-pixels 1048576 --max-body-bytes 4194304 --request-timeout-ms 5000 \
    --log-format json >"$LOG" 2>&1 &
PID=$!
cleanup() {
    if kill -0 "$PID" 2>/dev/null; then
        kill -TERM "$PID" 2>/dev/null || true
        for _ in $(seq 50); do kill -0 "$PID" 2>/dev/null || break; sleep 0.2; done
        kill -KILL "$PID" 2>/dev/null || true
    fi
}
trap cleanup EXIT

ready=0
for _ in $(seq 300); do
    if ! kill -0 "$PID" 2>/dev/null; then
        echo "schemathesis.sh: server exited during start-up:"; cat "$LOG"; exit 1
    fi
    if python3 - "$BASE/health/ready" <<'PY' 2>/dev/null; then ready=1; break; fi
import sys, urllib.request
sys.exit(0 if urllib.request.urlopen(sys.argv[1], timeout=1).status == 200 else 1)
PY
    sleep 0.2
done
[ "$ready" = 1 ] || { echo "schemathesis.sh: server not ready after 60 s"; cat "$LOG"; exit 1; }

set +e
# Run from the target dir so schemathesis' cache (.schemathesis/) stays out of the repo.
# .ci/schemathesis_hooks.py drops one known multipart false positive (see there and the toml).
(cd "$TARGET" && SCHEMATHESIS_HOOKS="${ST_HOOKS:-$ROOT/.ci/schemathesis_hooks.py}" \
    timeout $((MAX_TIME + 120)) "$VENV/bin/schemathesis" --config-file "$ROOT/.ci/schemathesis.toml" \
    run "$BASE/openapi.json" \
    --max-examples "$MAX_EXAMPLES" \
    --max-time "$MAX_TIME" \
    --seed "$SEED" \
    --workers 2 \
    --request-timeout 10 \
    --no-color)
rc=$?
kill -TERM "$PID"
wait "$PID"
src=$?
set -e
trap - EXIT
if [ "$src" -ne 0 ]; then
    echo "schemathesis.sh: server exited $src after SIGTERM"; tail -n 50 "$LOG"; exit 1
fi
if [ "$rc" -ne 0 ]; then
    echo "schemathesis.sh: schemathesis failed (rc=$rc); server log: $LOG"; exit "$rc"
fi
rm -f "$LOG"
echo "schemathesis.sh: ok"
