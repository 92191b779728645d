#!/usr/bin/env bash
# `make demo`: the README's main job — the demo face through the service, end to end.
#   1. the service: scripts/serve.sh in the background (Redis, the API on SQLite under
#      $FACECLONING_DATA_DIR (default ./var), one worker, the built frontend), or the one already
#      answering on 127.0.0.1:$FACECLONING_PORT (default 8000), which is then left as it is
#   2. a user "demo" and its token (facecloning admin create-user; kept in $DATA/demo.token)
#   3. the demo bundle (facecloning demo build) from ${FACECLONING_SHARED_DATA:-../shared/data}/ict-face
#   4. scripts/demo_service.py: upload, mesh (at FACECLONING_DEMO_EDGE_MM, default 9 mm), simulate the
#      expressions, fit actuation, optimize thickness, error maps, mold; results downloaded to
#      $DATA/demo/results/<time>/, and a table of the steps
#   5. where the results and the viewer are. Run from a terminal, the service it started then keeps
#      serving so the viewer can be opened (Ctrl-C stops it); otherwise (CI, a pipe) it is stopped and
#      `make serve` brings the same data back. FACECLONING_DEMO_KEEP_SERVING=1|0 decides instead.
# Exit status: 0 when every step succeeded, 1 when one failed (the table says which), 2 on set-up errors.
set -euo pipefail
cd "$(dirname "$0")/.."
BIN="$PWD/.venv/bin"
export FACECLONING_PORT="${FACECLONING_PORT:-8000}"
export FACECLONING_DATA_DIR="$(mkdir -p "${FACECLONING_DATA_DIR:-./var}" && cd "${FACECLONING_DATA_DIR:-./var}" && pwd)"
DATA="$FACECLONING_DATA_DIR"
DEMO="$DATA/demo"
URL="http://127.0.0.1:$FACECLONING_PORT"
mkdir -p "$DEMO" "$DATA/logs"
started=$(date +%s)

answers() { (exec 3<>"/dev/tcp/127.0.0.1/$1") 2>/dev/null; }
healthy() { $BIN/python -c 'import sys, httpx; sys.exit(httpx.get(sys.argv[1] + "/api/health", timeout=5).status_code != 200)' "$URL" 2>/dev/null; }

serve_pid=""
stop_service() {
  if [ -n "$serve_pid" ] && kill -0 "$serve_pid" 2>/dev/null; then
    echo "demo: stopping the service it started"
    kill -TERM "$serve_pid" 2>/dev/null || true
    wait "$serve_pid" 2>/dev/null || true
  fi
  serve_pid=""
}
trap stop_service EXIT
trap 'exit 130' INT
trap 'exit 143' TERM

# 1. The service.
if answers "$FACECLONING_PORT"; then
  healthy || { echo "demo: port $FACECLONING_PORT is taken by something that is not facecloning (set FACECLONING_PORT)" >&2; exit 2; }
  echo "demo: using the service already running at $URL (data: $DATA)"
else
  if [ ! -f frontend/dist/index.html ] && [ -d frontend/node_modules ] && command -v npx >/dev/null; then
    echo "demo: building the frontend (frontend/dist)"
    (cd frontend && npx vite build --logLevel warn) >"$DATA/logs/frontend-build.log" 2>&1 \
      || echo "demo: the frontend build failed (see $DATA/logs/frontend-build.log); continuing without the viewer"
  fi
  echo "demo: starting the service (scripts/serve.sh; log: $DATA/logs/serve.log)"
  bash scripts/serve.sh >"$DATA/logs/serve.log" 2>&1 &
  serve_pid=$!
  for _ in $(seq 300); do
    healthy && break
    kill -0 "$serve_pid" 2>/dev/null || { echo "demo: the service did not start:" >&2; tail -20 "$DATA/logs/serve.log" >&2; exit 2; }
    sleep 0.5
  done
  healthy || { echo "demo: the API did not answer within 150 s (see $DATA/logs/)" >&2; exit 2; }
fi

# 2. A user and its token (the last line of create-user), reused while it stays valid.
token_ok() {
  [ -s "$DEMO.token" ] && $BIN/python -c 'import sys, httpx
r = httpx.get(sys.argv[1] + "/api/users/me", headers={"Authorization": "Bearer " + sys.argv[2]}, timeout=10)
sys.exit(r.status_code != 200)' "$URL" "$(cat "$DEMO.token")" 2>/dev/null
}
if ! token_ok; then
  (
    umask 077
    { $BIN/facecloning admin create-user demo 2>/dev/null || $BIN/facecloning admin create-user "demo-$(date +%Y%m%d-%H%M%S)"; } \
      | tail -1 >"$DEMO.token"
  )
  token_ok || { echo "demo: could not create a user (facecloning admin create-user)" >&2; exit 2; }
fi
TOKEN="$(cat "$DEMO.token")"

# 3. The demo bundle, zipped as an upload.
echo "demo: building the demo bundle (facecloning demo build)"
rm -rf "$DEMO/bundle" "$DEMO/bundle.zip"
$BIN/facecloning demo build --out "$DEMO/bundle" | tail -1
(cd "$DEMO/bundle" && $BIN/python -c 'import pathlib, sys, zipfile
with zipfile.ZipFile(sys.argv[1], "w", zipfile.ZIP_DEFLATED) as z:
    for p in sorted(pathlib.Path(".").rglob("*")):
        if p.is_file(): z.write(p, p.as_posix())' "$DEMO/bundle.zip")

# 4. The jobs, run by the service's worker; this client only submits, waits and downloads.
results="$DEMO/results/$(date +%Y%m%d-%H%M%S)"
status=0
$BIN/python scripts/demo_service.py "$URL" "$TOKEN" "$DEMO/bundle.zip" "$results" || status=$?

# 5. Where everything is.
echo "demo: token for the viewer and the API: $TOKEN  (kept in $DEMO.token)"
echo "demo: finished in $(( $(date +%s) - started )) s with exit status $status"
keep="${FACECLONING_DEMO_KEEP_SERVING:-}"
[ -z "$keep" ] && { [ -t 0 ] && [ -t 1 ] && keep=1 || keep=0; }
if [ -n "$serve_pid" ]; then
  if [ "$keep" = "1" ]; then
    echo "demo: the service keeps serving at $URL — Ctrl-C stops it (results stay in $DATA)"
    wait "$serve_pid" || true
  else
    echo "demo: run 'make serve' to browse these results again at $URL (they stay in $DATA)"
  fi
fi
exit "$status"
