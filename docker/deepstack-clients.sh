#!/usr/bin/env bash
# The real DeepStack Python clients against a running depthprior server.
#
#   docker/deepstack-clients.sh [URL] [IMAGE] [CUSTOM_MODEL]
#   docker/deepstack-clients.sh --capture DIR [IMAGE] [CUSTOM_MODEL]
#
#   URL           server to call (default http://127.0.0.1:8080; the clients speak plain HTTP)
#   IMAGE         image file to send (default: a 64x48 grey PNG drawn here)
#   CUSTOM_MODEL  the {name} of /v1/vision/custom/{name}: a model or a class name (default box)
#   API_KEY       environment: the key deepstack-python sends as its api_key field (default
#                 empty, as the client sends it); codeproject-ai-api sends no key
#   MIN_CONFIDENCE environment: the clients' min_confidence (default 0.45, their default)
#
# Installs deepstack-python 0.9 and codeproject-ai-api 0.1 (PyPI, with pillow, which both
# import without declaring it) into a venv under ${TMPDIR:-/tmp}, then, with each client,
# calls object detection (POST /v1/vision/detection), custom-model detection
# (POST /v1/vision/custom/CUSTOM_MODEL) and a custom model that does not exist (expected to be
# refused with 404), and prints what the client parsed. It starts no server: start one first,
# e.g. `depthprior serve --models tests/data/models --addr 127.0.0.1:8080`. Exit status 1 when
# an expected call failed. Not part of `cargo test` or `.ci/run`.
#
# --capture DIR: instead, point the clients at a recorder on a free 127.0.0.1 port (started and
# stopped by this script) and write each request they send, as raw HTTP, to DIR. That is how
# tests/data/deepstack/*.http were made (API_KEY=s3cret MIN_CONFIDENCE=0.55, CUSTOM_MODEL box);
# tests/it/server.rs replays them.
set -euo pipefail

CAPTURE=
if [ "${1:-}" = "--capture" ]; then
    CAPTURE=${2:?--capture needs a directory}
    shift 2
    URL=
else
    URL=${1:-http://127.0.0.1:8080}
    shift || true
fi
IMAGE=${1:-}
CUSTOM_MODEL=${2:-box}

VENV=${TMPDIR:-/tmp}/depthprior-deepstack-clients-venv
PINS="deepstack-python==0.9 codeproject-ai-api==0.1 pillow"
if ! "$VENV/bin/python" -c 'import deepstack.core, codeprojectai.core, PIL' 2>/dev/null; then
    echo "deepstack-clients.sh: installing $PINS into $VENV" >&2
    python3 -m venv "$VENV"
    # shellcheck disable=SC2086 # PINS is a list of requirements
    timeout 600 "$VENV/bin/pip" install --quiet --disable-pip-version-check $PINS
fi

export URL IMAGE CUSTOM_MODEL CAPTURE
export API_KEY=${API_KEY:-}
export MIN_CONFIDENCE=${MIN_CONFIDENCE:-0.45}
exec "$VENV/bin/python" - <<'PY'
import io, os, sys, threading, urllib.parse
from http.server import BaseHTTPRequestHandler, HTTPServer

from PIL import Image
from deepstack.core import DeepstackObject, DeepstackException, get_objects_summary
from codeprojectai.core import CodeProjectAIObject, CodeProjectAIException

custom = os.environ["CUSTOM_MODEL"]
min_conf = float(os.environ["MIN_CONFIDENCE"])
api_key = os.environ["API_KEY"]
capture = os.environ["CAPTURE"]

if os.environ["IMAGE"]:
    with open(os.environ["IMAGE"], "rb") as f:
        image = f.read()
else:
    img = Image.new("L", (64, 48), 30)
    img.paste(220, (16, 12, 40, 36))
    buf = io.BytesIO()
    img.save(buf, format="PNG")
    image = buf.getvalue()

recorded = []
if capture:
    class Recorder(BaseHTTPRequestHandler):
        def do_POST(self):
            body = self.rfile.read(int(self.headers["Content-Length"]))
            head = f"{self.command} {self.path} HTTP/1.1\r\n" + "".join(
                f"{k}: {v}\r\n" for k, v in self.headers.items()
            )
            recorded.append(head.encode() + b"\r\n" + body)
            out = b'{"success": true, "predictions": [], "count": 0}'
            self.send_response(200)
            self.send_header("Content-Type", "application/json")
            self.send_header("Content-Length", str(len(out)))
            self.end_headers()
            self.wfile.write(out)

        def log_message(self, *args):
            pass

    server = HTTPServer(("127.0.0.1", 0), Recorder)
    threading.Thread(target=server.serve_forever, daemon=True).start()
    host, port = "127.0.0.1", server.server_address[1]
else:
    u = urllib.parse.urlsplit(os.environ["URL"])
    if u.scheme != "http" or not u.hostname:
        sys.exit(f"deepstack-clients.sh: {os.environ['URL']!r}: the clients speak http://HOST:PORT only")
    host, port = u.hostname, u.port or 80

calls = [
    ("deepstack-python-0.9", "detection", lambda: DeepstackObject(
        ip=host, port=port, api_key=api_key, min_confidence=min_conf)),
    ("deepstack-python-0.9", "custom", lambda: DeepstackObject(
        ip=host, port=port, api_key=api_key, min_confidence=min_conf, custom_model=custom)),
    ("codeproject-ai-api-0.1", "detection", lambda: CodeProjectAIObject(
        ip=host, port=port, min_confidence=min_conf)),
    ("codeproject-ai-api-0.1", "custom", lambda: CodeProjectAIObject(
        ip=host, port=port, min_confidence=min_conf, custom_model=custom)),
]
if not capture:
    calls += [
        ("deepstack-python-0.9", "unknown", lambda: DeepstackObject(
            ip=host, port=port, api_key=api_key, custom_model="no-such-model")),
        ("codeproject-ai-api-0.1", "unknown", lambda: CodeProjectAIObject(
            ip=host, port=port, custom_model="no-such-model")),
    ]

failed = 0
for client, what, make in calls:
    obj = make()
    label = f"{client} {what:9} POST {obj._url_detect.split(str(port), 1)[1]}"
    try:
        preds = obj.detect(image)
    except (DeepstackException, CodeProjectAIException) as e:
        ok = what == "unknown" and "404" in str(e)
        failed += not ok
        print(f"{label}: {'refused as expected' if ok else 'FAILED'}: {e}")
        continue
    if what == "unknown":
        failed += 1
        print(f"{label}: FAILED: an unknown model was accepted ({len(preds)} predictions)")
        continue
    print(f"{label}: {len(preds)} predictions, summary {get_objects_summary(preds)}")
    for p in preds[:3]:
        print(f"    {p['label']} {p['confidence']:.3f} "
              f"[{p['x_min']}, {p['y_min']}, {p['x_max']}, {p['y_max']}]")

if capture:
    os.makedirs(capture, exist_ok=True)
    for (client, what, _), raw in zip(calls, recorded):
        path = os.path.join(capture, f"{client}-{what}.http")
        with open(path, "wb") as f:
            f.write(raw)
        print(f"wrote {path} ({len(raw)} bytes)")
sys.exit(1 if failed else 0)
PY
