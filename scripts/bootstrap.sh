#!/usr/bin/env bash
# Set up everything the service (or, with --test, the test suite) needs on a fresh Debian machine:
# the Debian packages listed in packages/*.txt, a virtual environment in .venv, and the package itself.
# Idempotent and quick when nothing changed.
set -euo pipefail
cd "$(dirname "$0")/.."

want_test=0
[ "${1:-}" = "--test" ] && want_test=1

lists=(packages/apt-runtime.txt)
[ $want_test = 1 ] && lists+=(packages/apt-test.txt)

pkgs=$(grep -hvE '^\s*(#|$)' "${lists[@]}" | tr '\n' ' ')
missing=()
for p in $pkgs; do
  dpkg-query -W -f='${Status}' "$p" 2>/dev/null | grep -q "install ok installed" || missing+=("$p")
done
PY=${PYTHON:-python3}
if ! "$PY" -c 'import sys, venv, ensurepip; assert sys.version_info >= (3, 11)' 2>/dev/null; then
  missing+=(python3 python3-venv)
fi
if [ ${#missing[@]} -gt 0 ]; then
  echo "bootstrap: installing Debian packages: ${missing[*]}" >&2
  SUDO=""
  [ "$(id -u)" = 0 ] || SUDO="sudo"
  $SUDO apt-get update -qq
  DEBIAN_FRONTEND=noninteractive $SUDO apt-get install -y -qq --no-install-recommends "${missing[@]}" >/dev/null
fi

extras=""
[ $want_test = 1 ] && extras="[test]"
stamp=".venv/.installed${extras}"
digest=$(cat pyproject.toml packages/constraints.txt | sha256sum | cut -c1-16)
if [ ! -x .venv/bin/python ]; then
  "$PY" -m venv .venv
fi
if [ ! -f "$stamp" ] || [ "$(cat "$stamp")" != "$digest" ]; then
  echo "bootstrap: installing ssao-service${extras} into .venv" >&2
  .venv/bin/python -m pip install -q --upgrade pip >/dev/null 2>&1 || true
  # Within the tested versions (packages/constraints.txt says why and how to update them).
  .venv/bin/python -m pip install -q -c packages/constraints.txt -e ".${extras}" 2>&1 | grep -vE '^WARNING: (Location|Skipping)' || true
  .venv/bin/python -c 'import service, moderngl, trimesh, embreex' # fail here, not in the first request
  echo "$digest" > "$stamp"
fi
