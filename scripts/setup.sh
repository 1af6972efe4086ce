#!/usr/bin/env bash
# Installs what facegeo needs on a fresh Debian machine: the Debian packages for offscreen GL
# (EGL and OSMesa through Mesa llvmpipe) and a virtual environment in .venv with the package.
# Idempotent: re-running skips what is already there.
# FACEGEO_EXTRAS picks the optional extras (default "dev,detect,batch"); for the eos comparison of
# benchmarks/bench_eos.py: FACEGEO_EXTRAS=dev,detect,batch,bench bash scripts/setup.sh. Install extras
# through this script, not with a bare pip: pip would put back the PyOpenGL 3.1.0 that pyrender pins.
set -euo pipefail
cd "$(dirname "$0")/.."

need_apt=0
for lib in libEGL_mesa.so.0 libOSMesa.so libgbm.so.1 libGL.so.1; do
    ldconfig -p | grep -q "$lib" || need_apt=1
done
[ -e /usr/lib/x86_64-linux-gnu/dri/swrast_dri.so ] || [ -n "$(ls /usr/lib/*/dri/swrast_dri.so 2>/dev/null)" ] || need_apt=1
if [ "$need_apt" = 1 ]; then
    echo "[setup] installing Debian packages for offscreen GL" >&2
    SUDO=""; [ "$(id -u)" = 0 ] || SUDO="sudo"
    $SUDO apt-get update -qq
    DEBIAN_FRONTEND=noninteractive $SUDO apt-get install -y -qq \
        libegl1 libegl-mesa0 libgl1-mesa-dri libgbm1 libosmesa6 libgl1 >/dev/null
fi

[ -x .venv/bin/python ] || python3 -m venv .venv
stamp=".venv/.setup-stamp"
extras="${FACEGEO_EXTRAS:-dev,detect,batch}"
want="$( (cat pyproject.toml scripts/setup.sh; echo "$extras") | sha1sum | cut -d' ' -f1)"
if [ "$(cat "$stamp" 2>/dev/null)" != "$want" ]; then
    echo "[setup] installing Python packages into .venv" >&2
    .venv/bin/python -m pip install -q --upgrade pip
    .venv/bin/python -m pip install -q -e ".[$extras]"
    # pyrender pins PyOpenGL 3.1.0, which cannot load OSMesa; 3.1.7 works for EGL and OSMesa.
    .venv/bin/python -m pip install -q --no-deps "PyOpenGL==3.1.7"
    echo "$want" > "$stamp"
fi
