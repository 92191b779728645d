#!/usr/bin/env bash
# `make lint`'s browser half: ESLint (eslint.config.js) and Prettier (.prettierrc.json) on frontend/,
# with the locked npm packages. `npx prettier --write .` in frontend/ fixes what Prettier finds.
set -euo pipefail
cd "$(dirname "$0")/../frontend"
command -v npm >/dev/null || { echo "lint_frontend: npm (Node.js >= 20.19) is needed" >&2; exit 1; }
npm ci --no-audit --no-fund --prefer-offline --loglevel=error
npm run --silent lint
