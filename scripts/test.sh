#!/usr/bin/env bash
# Run the whole test suite (lint included) after setting up what it needs.
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/bootstrap.sh --test
.venv/bin/ruff check service tests bench
.venv/bin/ruff format --check service tests bench README.md  # README: its Python blocks too
.venv/bin/lint-imports --no-cache >/dev/null || .venv/bin/lint-imports --no-cache  # the layer contract (pyproject.toml)
exec .venv/bin/python -m pytest "$@"
