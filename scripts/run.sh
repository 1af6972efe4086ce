#!/usr/bin/env bash
# The two entry points of the README:
#   bash scripts/run.sh demo [OUT]   the main job on the embedded synthetic corpus (default out/demo)
#   bash scripts/run.sh test         the whole test suite (tests/ and render_tests/)
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup.sh
# One BLAS / OpenMP thread per process: the test workers (and the demo's fits) share few cores,
# and threaded kernels oversubscribe them. An explicit setting in the environment wins.
export OPENBLAS_NUM_THREADS="${OPENBLAS_NUM_THREADS:-1}" OMP_NUM_THREADS="${OMP_NUM_THREADS:-1}" \
       MKL_NUM_THREADS="${MKL_NUM_THREADS:-1}"
case "${1:-}" in
    demo) shift; exec .venv/bin/facegeo demo --out "${1:-out/demo}" ;;
    # --dist loadscope: each test module runs in one worker, so module fixtures are built once.
    test) shift; exec .venv/bin/python -m pytest -n 2 --dist loadscope "$@" ;;
    *) echo "usage: bash scripts/run.sh demo [OUT] | test [pytest args]" >&2; exit 2 ;;
esac
