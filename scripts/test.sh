#!/usr/bin/env bash
# The test suite, in the project's own environment.  The browser tests drive Debian's chromium:
# installed here when missing and we are root (otherwise those tests are skipped, and say so).
set -euo pipefail
cd "$(dirname "$0")/.."
if ! command -v chromium >/dev/null 2>&1 && [ "$(id -u)" = 0 ] && command -v apt-get >/dev/null 2>&1; then
  (apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq chromium) >/dev/null 2>&1 \
    || echo "warning: could not install chromium; the browser tests will be skipped" >&2
fi
bash scripts/bootstrap.sh test,cozmo,cluster
exec .venv/bin/python -m pytest "$@"
