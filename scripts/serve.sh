#!/usr/bin/env bash
# `make serve`: the whole facecloning stack on this machine, in the foreground (Ctrl-C stops it all).
#   Redis      the one at $REDIS_URL (default 127.0.0.1:6379) when it answers; else, for a local URL,
#              redis-server is started on that port (apt-installed if missing), requiring a password
#              (the URL's, else one kept in $DATA/redis/password)
#   API        uvicorn on 127.0.0.1:${FACECLONING_PORT:-8000}, SQLite under ${FACECLONING_DATA_DIR:-./var}
#              (DATABASE_URL overrides), serving frontend/dist at / when it has been built
#   worker     one Celery worker process
#   head       the simulated animatronic head (Modbus, 127.0.0.1:5020) and the gateway (HTTP, :8100)
# On first start (no users yet) it creates the user "admin" and prints its token (kept in $DATA/admin.token).
set -euo pipefail
cd "$(dirname "$0")/.."
BIN=.venv/bin
export FACECLONING_PORT="${FACECLONING_PORT:-8000}"
export FACECLONING_DATA_DIR="$(mkdir -p "${FACECLONING_DATA_DIR:-./var}" && cd "${FACECLONING_DATA_DIR:-./var}" && pwd)"
export REDIS_URL="${REDIS_URL:-redis://127.0.0.1:6379/0}"
DATA="$FACECLONING_DATA_DIR"
LOGS="$DATA/logs"
mkdir -p "$LOGS"

answers() { (exec 3<>"/dev/tcp/127.0.0.1/$1") 2>/dev/null; }
pids=()       # everything we started, stopped on exit
essential=()  # the processes whose exit ends `make serve`
cleanup() {
  for pid in "${pids[@]}"; do kill "$pid" 2>/dev/null || true; done
  wait 2>/dev/null || true
}
# A signal ends the script (and so runs cleanup once, on EXIT) instead of resuming after `wait`.
trap cleanup EXIT
trap 'exit 130' INT
trap 'exit 143' TERM

# Our own Redis, password-protected, when nothing answers at a loopback REDIS_URL (scripts/local_redis.sh).
source scripts/local_redis.sh
start_local_redis "$DATA" "$LOGS" || exit 1
if [ "$REDIS_PID" != 0 ]; then pids+=("$REDIS_PID"); essential+=("$REDIS_PID"); fi

$BIN/facecloning admin migrate
if [ ! -s "$DATA/admin.token" ]; then
  users=$($BIN/python -c 'from sqlalchemy import func, select
from backend.db import session_factory
from backend.models import User
with session_factory()() as s: print(s.scalar(select(func.count()).select_from(User)))')
  if [ "$users" = "0" ]; then
    (umask 077; $BIN/facecloning admin create-user admin --admin | tail -1 > "$DATA/admin.token")
  fi
fi

$BIN/uvicorn backend.main:app --host 127.0.0.1 --port "$FACECLONING_PORT" >>"$LOGS/api.log" 2>&1 &
pids+=($!); essential+=($!)
# The worker runs at a lower priority: on one machine the API (and the browser watching a job) answers
# first and the computation takes what is left (benchmarks/bench_service.py measures the difference).
nice -n "${FACECLONING_WORKER_NICENESS:-10}" \
  $BIN/celery -A worker.celery_app worker --pool prefork --concurrency 1 -Q facecloning -n "worker1@%h" \
  --without-gossip --without-mingle --loglevel info >>"$LOGS/worker.log" 2>&1 &
pids+=($!); essential+=($!)
# Without a shared token the gateway runs in its local-demo mode (loopback only).
[ -n "${GATEWAY_TOKEN:-}" ] || export GATEWAY_MODE="${GATEWAY_MODE:-development}"
# Users call the gateway with their own API tokens; this API says whose a token is.
export GATEWAY_USERS_URL="${GATEWAY_USERS_URL:-http://127.0.0.1:$FACECLONING_PORT/api/users/me}"
if $BIN/facecloning simulated-head --help >/dev/null 2>&1 && $BIN/facecloning gateway --help >/dev/null 2>&1; then
  answers 5020 || { $BIN/facecloning simulated-head --port 5020 >>"$LOGS/head.log" 2>&1 & pids+=($!); }
  answers 8100 || { $BIN/facecloning gateway --head 127.0.0.1:5020 --port 8100 >>"$LOGS/gateway.log" 2>&1 & pids+=($!); }
else
  echo "serve: no simulated head / gateway commands in this build; skipping them"
fi

for _ in $(seq 150); do answers "$FACECLONING_PORT" && break; sleep 0.2; done
answers "$FACECLONING_PORT" || { echo "serve: the API did not start (see $LOGS/api.log)" >&2; exit 1; }
echo "facecloning is serving:"
echo "  API       http://127.0.0.1:$FACECLONING_PORT/api/  (docs: /api/docs, schema: /api/openapi.json)"
[ -f frontend/dist/index.html ] && echo "  frontend  http://127.0.0.1:$FACECLONING_PORT/"
for _ in $(seq 50); do answers 8100 && break; sleep 0.2; done
answers 8100 && echo "  gateway   http://127.0.0.1:8100/  (simulated head on Modbus 127.0.0.1:5020)"
echo "  data      $DATA  (logs in $LOGS)"
[ -s "$DATA/admin.token" ] && echo "  token     $(cat "$DATA/admin.token")  (user admin; more: facecloning admin create-user NAME)"
echo "Ctrl-C stops everything."
wait -n "${essential[@]}"
echo "serve: a process exited; stopping the rest (logs in $LOGS)" >&2
exit 1
