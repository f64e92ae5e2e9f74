#!/usr/bin/env bash
# Idempotent set-up used by `make verify` and `make test`:
#   1. Debian packages (dolfinx, gmsh, ...) from tools/apt-packages.txt, installed only if missing;
#   2. .venv made by /usr/bin/python3 -m venv --system-site-packages (sees Debian's dolfinx);
#   3. the project installed editable with its pip dependencies, with numpy (and scipy) pinned to
#      the versions Debian's petsc4py/dolfinx were built against, so pip never replaces them.
# A second run checks, finds everything in place and returns in about a second.
set -euo pipefail
cd "$(dirname "$0")/.."

missing=()
while read -r pkg; do
    [ -z "$pkg" ] && continue
    case "$pkg" in \#*) continue ;; esac
    dpkg-query -W -f='${Status}' "$pkg" 2>/dev/null | grep -q "install ok installed" || missing+=("$pkg")
done < tools/apt-packages.txt
if [ ${#missing[@]} -gt 0 ]; then
    echo "bootstrap: installing Debian packages: ${missing[*]}"
    SUDO=""
    [ "$(id -u)" -ne 0 ] && SUDO="sudo"
    $SUDO apt-get update -qq
    DEBIAN_FRONTEND=noninteractive $SUDO apt-get install -y -qq "${missing[@]}" >/dev/null
fi

if [ ! -x .venv/bin/python ]; then
    echo "bootstrap: creating .venv (system site packages visible)"
    /usr/bin/python3 -m venv --system-site-packages .venv
fi

# Reinstall only when the dependency list changed.
stamp=".venv/.bootstrap-$(cat pyproject.toml tools/apt-packages.txt | sha1sum | cut -c1-12)"
if [ ! -f "$stamp" ]; then
    echo "bootstrap: installing the project and its pip dependencies into .venv"
    /usr/bin/python3 - > .venv/constraints.txt <<'PY'
import numpy, scipy
print(f"numpy=={numpy.__version__}")
print(f"scipy=={scipy.__version__}")
PY
    if ! .venv/bin/python -m pip install -q --disable-pip-version-check -c .venv/constraints.txt -e ".[dev]" \
            > .venv/pip.log 2>&1; then
        tail -n 30 .venv/pip.log
        echo "bootstrap: pip install failed (full log: .venv/pip.log)" >&2
        exit 1
    fi
    .venv/bin/python -c "import dolfinx, numpy, numba, gmsh; print('bootstrap: dolfinx', dolfinx.__version__, 'numpy', numpy.__version__, 'numba', numba.__version__)"
    rm -f .venv/.bootstrap-*
    touch "$stamp"
fi
