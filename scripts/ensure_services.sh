#!/usr/bin/env bash
# Makes sure the services the tests and `make serve` need answer on loopback:
# Redis on 127.0.0.1:6379 and PostgreSQL on 127.0.0.1:5432. Uses the running ones when they answer,
# otherwise starts them, installing the Debian packages first when they are missing.
set -euo pipefail

answers() { (exec 3<>"/dev/tcp/127.0.0.1/$1") 2>/dev/null; }
sudo=""; [ "$(id -u)" -ne 0 ] && command -v sudo >/dev/null && sudo="sudo"
apt_install() {
  export DEBIAN_FRONTEND=noninteractive
  $sudo apt-get update -qq && $sudo apt-get install -y -qq --no-install-recommends "$@"
}

if ! answers 6379; then
  command -v redis-server >/dev/null || apt_install redis-server
  mkdir -p /tmp/facecloning-redis
  redis-server --daemonize yes --bind 127.0.0.1 --port 6379 --save "" --appendonly no \
    --dir /tmp/facecloning-redis --logfile /tmp/facecloning-redis/redis.log
  for _ in $(seq 50); do answers 6379 && break; sleep 0.1; done
fi
answers 6379 || { echo "ensure_services: Redis does not answer on 127.0.0.1:6379" >&2; exit 1; }

if ! answers 5432; then
  if ! ls /etc/postgresql/*/main >/dev/null 2>&1; then apt_install postgresql; fi
  version=$(ls /etc/postgresql | sort -V | tail -1)
  $sudo pg_ctlcluster --skip-systemctl-redirect "$version" main start || true
  for _ in $(seq 100); do answers 5432 && break; sleep 0.1; done
fi
answers 5432 || { echo "ensure_services: PostgreSQL does not answer on 127.0.0.1:5432" >&2; exit 1; }
echo "ensure_services: redis 127.0.0.1:6379 and postgresql 127.0.0.1:5432 answer"
