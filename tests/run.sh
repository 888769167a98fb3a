#!/usr/bin/env bash
# Set up the environment (examples/setup_env.sh) and run the test suite. Extra arguments go to pytest,
# e.g. `bash tests/run.sh -m slow` for the long end-to-end runs, `bash tests/run.sh -m "slow or not slow"` for all.
set -euo pipefail
cd "$(dirname "$0")/.."
source examples/setup_env.sh
# The suite runs on the CPU: one OpenMP thread (on 2 shared cores two made steps 20-50x slower), unless set.
export OMP_NUM_THREADS="${OMP_NUM_THREADS:-1}"
if [ "$#" -eq 0 ]; then set -- -m "not slow"; fi
# The test files spread over the cores (pytest-xdist), each file on one worker so its module fixtures (a tiny
# pretrained encoder, recorded demos) are built once: about half the wall time on 2 cores. PSG_TEST_WORKERS=0 runs
# serially; the test extra installs pytest-xdist.
# (nproc alone would answer OMP_NUM_THREADS, set to 1 above.)
WORKERS="${PSG_TEST_WORKERS:-$(env -u OMP_NUM_THREADS -u OMP_THREAD_LIMIT nproc 2>/dev/null || echo 1)}"
if [ "$WORKERS" -gt 1 ] && "$PY" -c "import xdist" >/dev/null 2>&1; then
  set -- -n "$WORKERS" --dist loadfile "$@"
fi
exec "$PY" -m pytest -q -ra "$@"
