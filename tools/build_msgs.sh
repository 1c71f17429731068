#!/usr/bin/env bash
# Build a ROS 2 interface package (ament_cmake + rosidl) with plain cmake against the venv's ROS wheels.
# Usage: tools/build_msgs.sh <pkg_dir> <install_prefix>
# The venv is $VENV, else $VIRTUAL_ENV, else <install_prefix> when it holds bin/python.
set -euo pipefail

if [[ $# -ne 2 ]]; then
    echo "usage: $0 <pkg_dir> <install_prefix>" >&2
    exit 2
fi
SRC=$(cd "$1" && pwd)
PREFIX=$(mkdir -p "$2" && cd "$2" && pwd)
VENV=${VENV:-${VIRTUAL_ENV:-}}
if [[ -z "$VENV" && -x "$PREFIX/bin/python" ]]; then
    VENV=$PREFIX
fi
if [[ -z "$VENV" || ! -x "$VENV/bin/python" ]]; then
    echo "$0: no venv found; set VENV or activate the venv" >&2
    exit 2
fi
VENV=$(cd "$VENV" && pwd)
PY=$VENV/bin/python
export VIRTUAL_ENV=$VENV
export PATH=$VENV/bin:$PATH

# The wheels' exported CMake targets hard-code the manylinux build interpreter's include paths
# (/opt/python/cp3X-cp3X/...); point them at this venv's interpreter. Idempotent: patched files no longer match.
PYINC=$("$PY" -c 'import sysconfig; print(sysconfig.get_paths()["include"])')
NPINC=$("$PY" -c 'import numpy; print(numpy.get_include())')
{ grep -rl '/opt/python/cp3' "$VENV/share" --include='*.cmake' 2>/dev/null || true; } | xargs -r sed -i \
    -e "s#/opt/python/cp3[0-9]*-cp3[0-9]*/lib/python3\.[0-9]*/site-packages/numpy/_core/include#$NPINC#g" \
    -e "s#/opt/python/cp3[0-9]*-cp3[0-9]*/include/python3\.[0-9]*#$PYINC#g"

# rosidl finds its type-support generators through the ament index.
export AMENT_PREFIX_PATH=$VENV${AMENT_PREFIX_PATH:+:$AMENT_PREFIX_PATH}

BUILD=$(mktemp -d "${TMPDIR:-/tmp}/wiros-msgs-build.XXXXXX")
trap 'rm -rf "$BUILD"' EXIT

JOBS=$(nproc 2>/dev/null || echo 2)
cmake -S "$SRC" -B "$BUILD" -DCMAKE_PREFIX_PATH="$VENV" -DCMAKE_INSTALL_PREFIX="$PREFIX" \
    -DPython3_EXECUTABLE="$PY" -DBUILD_TESTING=OFF -DCMAKE_BUILD_TYPE=Release >"$BUILD/configure.log" 2>&1 \
    || { cat "$BUILD/configure.log" >&2; echo "$0: cmake configure of $SRC failed" >&2; exit 1; }
cmake --build "$BUILD" -j"$JOBS" >"$BUILD/build.log" 2>&1 \
    || { tail -n 100 "$BUILD/build.log" >&2; echo "$0: build of $SRC failed" >&2; exit 1; }
cmake --install "$BUILD" >"$BUILD/install.log" 2>&1 \
    || { cat "$BUILD/install.log" >&2; echo "$0: install of $SRC failed" >&2; exit 1; }
echo "built $(basename "$SRC") into $PREFIX"
