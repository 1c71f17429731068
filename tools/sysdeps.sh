#!/usr/bin/env bash
# System prerequisites of `make setup` on Debian: venv support, Python headers, a C++ compiler and cmake
# (the rf_msgs build). Installs the missing ones with apt-get when root; otherwise lists them and fails.
# Usage: tools/sysdeps.sh <python> <venv_dir>
set -euo pipefail
PY=${1:-python3.11}
VENV=${2:-.venv}

if ! command -v "$PY" >/dev/null; then
    echo "sysdeps: $PY not found; install Python 3.11 (Debian 12: apt-get install python3.11)" >&2
    exit 1
fi
ver=$("$PY" -c 'import sys; print(f"{sys.version_info[0]}.{sys.version_info[1]}")')
missing=()
if [[ ! -x "$VENV/bin/python" ]] && ! "$PY" -c 'import ensurepip' 2>/dev/null; then
    missing+=("python$ver-venv")
fi
if ! "$PY" -c 'import os, sysconfig, sys; sys.exit(not os.path.exists(os.path.join(sysconfig.get_paths()["include"], "Python.h")))'; then
    missing+=("python$ver-dev")
fi
command -v c++ >/dev/null || missing+=(g++)
command -v cmake >/dev/null || missing+=(cmake)

if [[ ${#missing[@]} -eq 0 ]]; then
    echo "sysdeps: build prerequisites present"
    exit 0
fi
if [[ $(id -u) -eq 0 ]] && command -v apt-get >/dev/null; then
    echo "sysdeps: installing ${missing[*]}"
    apt-get update
    DEBIAN_FRONTEND=noninteractive apt-get install -y "${missing[@]}"
else
    echo "sysdeps: missing ${missing[*]}; install them (apt-get install ${missing[*]}) or run make setup as root" >&2
    exit 1
fi
