#!/usr/bin/env bash
# The README's main command: set up .venv (examples/setup_env.sh), then run the end-to-end ALOHA transfer-cube job
# (record demos -> pretrain the grounded encoder -> train psg_jepa -> evaluate, print the success rate).
# Arguments go to examples/aloha_transfer_cube.py, e.g. `bash examples/quickstart.sh --config gpu`.
set -euo pipefail
cd "$(dirname "$0")/.."
source examples/setup_env.sh
exec "$PY" examples/aloha_transfer_cube.py "$@"
