#!/usr/bin/env bash
# Installs the Debian packages listed in requirements/apt-*.txt that are not installed yet.
# Guarded: does nothing when everything is present; uses sudo when not root; never fails silently.
set -euo pipefail
cd "$(dirname "$0")/.."
wanted=$(cat requirements/apt-*.txt 2>/dev/null | sed 's/#.*//' | tr -s ' \n' '\n' | sed '/^$/d' | sort -u)
[ -z "$wanted" ] && exit 0
missing=()
for pkg in $wanted; do
  dpkg-query -W -f='${Status}' "$pkg" 2>/dev/null | grep -q "install ok installed" || missing+=("$pkg")
done
[ ${#missing[@]} -eq 0 ] && exit 0
if ! command -v apt-get >/dev/null; then
  echo "install_system_deps: missing Debian packages (${missing[*]}) and no apt-get; install them by hand" >&2
  exit 1
fi
sudo=""
if [ "$(id -u)" -ne 0 ]; then
  if command -v sudo >/dev/null; then sudo="sudo"; else
    echo "install_system_deps: need root (or sudo) to install: ${missing[*]}" >&2; exit 1; fi
fi
echo "install_system_deps: installing ${missing[*]}"
export DEBIAN_FRONTEND=noninteractive
$sudo apt-get update -qq
$sudo apt-get install -y -qq --no-install-recommends "${missing[@]}"
