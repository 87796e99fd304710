#!/usr/bin/env bash
# One-command environment setup for Marangoni on Debian 12.
#
# - installs Debian's python3-openvdb (pyopenvdb 10, built for Debian's Python 3.11), python3-venv,
#   libgomp1 (Numba OpenMP threads) and libegl1 (off-screen previews) when missing (needs root; otherwise prints the exact command to run);
# - creates .venv with Debian's own /usr/bin/python3 and --system-site-packages, so pyopenvdb imports;
# - installs the project editable with its dev extras.
# Idempotent: when pyproject.toml has not changed since the last successful run it returns at once.
set -euo pipefail

root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
cd "$root"
venv="$root/.venv"
py=/usr/bin/python3
stamp="$venv/.marangoni-setup-stamp"
extras="${MARANGONI_EXTRAS:-dev}"

want_stamp="$(sha256sum pyproject.toml | cut -c1-64) extras=$extras"
if [ -x "$venv/bin/python" ] && [ -f "$stamp" ] && [ "$(cat "$stamp")" = "$want_stamp" ] \
   && "$venv/bin/python" -c "import pyopenvdb, numba, pxr, solver, pipeline" 2>/dev/null; then
    exit 0
fi

need_apt=()
if [ ! -x "$py" ]; then need_apt+=(python3); fi
if ! "$py" -c "import pyopenvdb" 2>/dev/null; then need_apt+=(python3-openvdb); fi
if ! "$py" -c "import ensurepip, venv" 2>/dev/null; then need_apt+=(python3-venv); fi
# Numba's OpenMP threading layer (the solver's default) needs libgomp.
if ! /sbin/ldconfig -p 2>/dev/null | grep -q "libgomp.so.1"; then need_apt+=(libgomp1); fi
# pyvista renders previews off-screen through EGL / OSMesa.
if ! /sbin/ldconfig -p 2>/dev/null | grep -q "libEGL.so.1"; then need_apt+=(libegl1); fi
if [ ${#need_apt[@]} -gt 0 ]; then
    if [ "$(id -u)" = 0 ] && command -v apt-get >/dev/null; then
        echo "[setup] installing Debian packages: ${need_apt[*]}" >&2
        export DEBIAN_FRONTEND=noninteractive
        apt-get update -qq
        apt-get install -y -qq "${need_apt[@]}" >/dev/null
    else
        echo "[setup] error: missing Debian packages: ${need_apt[*]}" >&2
        echo "[setup] run:  sudo apt-get update && sudo apt-get install -y ${need_apt[*]}" >&2
        echo "[setup] then run this script again." >&2
        exit 2
    fi
fi

if [ ! -x "$venv/bin/python" ] || ! "$venv/bin/python" -c "import pyopenvdb" 2>/dev/null; then
    echo "[setup] creating $venv with $py (--system-site-packages)" >&2
    rm -rf "$venv"
    "$py" -m venv --system-site-packages "$venv"
fi

echo "[setup] installing marangoni[$extras] (editable)" >&2
"$venv/bin/python" -m pip install -q --upgrade pip >/dev/null
"$venv/bin/python" -m pip install -q -e ".[$extras]"
"$venv/bin/python" -c "import pyopenvdb, numba, pxr, numpy; assert numpy.__version__ < '2'" \
    || { echo "[setup] error: environment check failed" >&2; exit 3; }
echo "$want_stamp" > "$stamp"
echo "[setup] ready: $venv" >&2
