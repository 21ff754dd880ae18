#!/usr/bin/env bash
# The main job: one simulated run of a situation, printing FE, valence and poses per iteration.
# Arguments, if any, are those of `pcm run` (default: situation1 --condition dp3 --seed 0).
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/bootstrap.sh
if [ $# -eq 0 ]; then set -- situation1 --condition dp3 --seed 0; fi
exec .venv/bin/pcm run "$@"
