# Sourced by scripts/serve.sh: `start_local_redis DATA LOGS` starts redis-server for a loopback
# REDIS_URL that nothing answers, with a password, so that no other local user or process can
# queue messages for the workers. The password is the URL's, or else one made once and kept in
# DATA/redis/password (mode 600); REDIS_URL is exported with it. The configuration (password
# included) is a mode-600 file, not the command line, which every local user can read in `ps`.
# Sets REDIS_PID to the server's pid (0 when a Redis already answered and was left as it is).
# Needs only bash and redis-server (apt-installed when missing).

# REDIS_URL's parts: redis://[[user]:password@]host[:port][/db]
_redis_url_parts() {
  local rest="${REDIS_URL#*://}" auth=""
  REDIS_SCHEME="${REDIS_URL%%://*}"
  if [[ "$rest" == *@* ]]; then auth="${rest%%@*}"; rest="${rest#*@}"; fi
  REDIS_PASSWORD=""; [[ "$auth" == *:* ]] && REDIS_PASSWORD="${auth#*:}"
  REDIS_LOCATION="$rest"
  local hostport="${rest%%/*}"
  REDIS_HOST="${hostport%%:*}"
  REDIS_PORT="6379"; [ "$hostport" != "$REDIS_HOST" ] && REDIS_PORT="${hostport##*:}"
  return 0
}

redis_answers() { (exec 3<>"/dev/tcp/$REDIS_HOST/$REDIS_PORT") 2>/dev/null; }

start_local_redis() {
  local data="$1" logs="$2"
  REDIS_PID=0
  _redis_url_parts
  redis_answers && return 0
  case "$REDIS_HOST" in
    127.0.0.1|localhost) ;;
    *) echo "serve: Redis at $REDIS_HOST:$REDIS_PORT does not answer" >&2; return 1 ;;
  esac
  if ! command -v redis-server >/dev/null; then
    local sudo=""; [ "$(id -u)" -ne 0 ] && sudo="sudo"
    DEBIAN_FRONTEND=noninteractive $sudo apt-get update -qq
    DEBIAN_FRONTEND=noninteractive $sudo apt-get install -y -qq --no-install-recommends redis-server
  fi
  mkdir -p "$data/redis"
  if [ -z "$REDIS_PASSWORD" ]; then
    if [ ! -s "$data/redis/password" ]; then
      (umask 077; od -An -tx1 -N24 /dev/urandom | tr -d ' \n' > "$data/redis/password")
    fi
    REDIS_PASSWORD="$(cat "$data/redis/password")"
    export REDIS_URL="$REDIS_SCHEME://:$REDIS_PASSWORD@$REDIS_LOCATION"
  fi
  case "$REDIS_PASSWORD" in
    *[!A-Za-z0-9._~-]*) echo "serve: REDIS_URL's password must be letters, digits and ._~- (it sits in a URL)" >&2
                       return 1 ;;
  esac
  # Append-only persistence: queued job messages survive a Redis restart.
  (umask 077; cat > "$data/redis/redis.conf" <<CONF
bind 127.0.0.1
port $REDIS_PORT
dir "$data/redis"
appendonly yes
save ""
logfile "$logs/redis.log"
requirepass "$REDIS_PASSWORD"
CONF
  )
  redis-server "$data/redis/redis.conf" </dev/null >/dev/null 2>&1 &
  REDIS_PID=$!
  for _ in $(seq 50); do redis_answers && break; sleep 0.1; done
  redis_answers || { echo "serve: redis-server did not start (see $logs/redis.log)" >&2; return 1; }
}
