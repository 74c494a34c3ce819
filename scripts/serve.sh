#!/usr/bin/env bash
# Start the service on http://127.0.0.1:8000 (SSAO_HOST / SSAO_PORT and other SSAO_* settings apply).
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/bootstrap.sh
exec .venv/bin/ssao-service serve "$@"
