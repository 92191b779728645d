#!/usr/bin/env bash
# `make test-frontend`: the browser app's suite. Installs the locked npm packages, runs the vitest unit
# tests (colour mapping, mesh decoding, progress stream client, job form defaults), builds the app into frontend/dist, then
# runs the Playwright end-to-end test against the real backend + worker (started on free ports with a
# temporary data directory by frontend/e2e/stack.mjs), once in Debian's Chromium and once in Debian's
# Firefox ESR (on a private Xvfb display). Screenshots of every main view land in
# frontend/test-results/<browser>/. FACECLONING_E2E_BROWSERS="chromium" runs only the ones named.
set -euo pipefail
cd "$(dirname "$0")/.."
browsers=${FACECLONING_E2E_BROWSERS:-chromium firefox}
command -v npm >/dev/null || { echo "test_frontend: npm (Node.js >= 20.19) is needed" >&2; exit 1; }
for b in $browsers; do
  case $b in
    chromium) [ -x /usr/bin/chromium ] || { echo "test_frontend: /usr/bin/chromium is missing (requirements/apt-frontend.txt; make install)" >&2; exit 1; } ;;
    firefox) for exe in /usr/bin/firefox-esr /usr/bin/Xvfb; do
        [ -x $exe ] || { echo "test_frontend: $exe is missing (requirements/apt-frontend.txt; make install)" >&2; exit 1; }
      done ;;
    *) echo "test_frontend: unknown browser '$b' in FACECLONING_E2E_BROWSERS (chromium, firefox)" >&2; exit 2 ;;
  esac
done
[ -x .venv/bin/facecloning ] || { echo "test_frontend: .venv is not installed (make install)" >&2; exit 1; }
bash scripts/ensure_services.sh >/dev/null  # the end-to-end test's worker needs Redis on 127.0.0.1:6379
cd frontend
npm ci --no-audit --no-fund --prefer-offline --loglevel=error
npx vitest run
npx vite build --logLevel warn
for b in $browsers; do
  FACECLONING_E2E_BROWSER=$b node --test --test-reporter=spec e2e/app.test.mjs
done
