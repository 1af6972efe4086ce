#!/usr/bin/env bash
# The two entry points of the README:
#   bash scripts/run.sh demo [OUT]   the main job on the embedded synthetic corpus (default out/demo)
#   bash scripts/run.sh test         the whole test suite (tests/ and render_tests/)
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup.sh
case "${1:-}" in
    demo) shift; exec .venv/bin/facegeo demo --out "${1:-out/demo}" ;;
    test) shift; exec .venv/bin/python -m pytest -n 2 "$@" ;;
    *) echo "usage: bash scripts/run.sh demo [OUT] | test [pytest args]" >&2; exit 2 ;;
esac
