#!/usr/bin/env bash
# `make demo`: the README's main job. Runs the demo and prints where its results are.
set -euo pipefail
cd "$(dirname "$0")/.."
out=var/demo
mkdir -p "$out"
.venv/bin/facecloning simulate examples/bar/problem.json --out "$out/bar"
echo "demo: result in $out/bar (result.vtu, summary.json)"
