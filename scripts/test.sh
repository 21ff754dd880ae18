#!/usr/bin/env bash
# The test suite, in the project's own environment.
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/bootstrap.sh test
exec .venv/bin/python -m pytest "$@"
