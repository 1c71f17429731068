#!/usr/bin/env bash
# Run the test suite with an isolated ROS 2 environment: loopback-only discovery, a random non-zero domain id,
# and ROS_HOME/ROS_LOG_DIR in a fresh temp dir (removed afterwards). Arguments go to pytest.
# pytest's "no tests collected" (exit 5) is a failure here: a suite that silently runs nothing must not pass.
set -euo pipefail

ROOT=$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)
VENV=${VENV:-$ROOT/.venv}
case $VENV in /*) ;; *) VENV=$ROOT/$VENV ;; esac
if [[ ! -x "$VENV/bin/python" ]]; then
    echo "run_tests.sh: no venv at $VENV; run 'make setup' first" >&2
    exit 1
fi

ROS_TMP=$(mktemp -d "${TMPDIR:-/tmp}/wiros-tests.XXXXXX")
trap 'rm -rf "$ROS_TMP"' EXIT

export AMENT_PREFIX_PATH=$VENV
export ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST
export ROS_DOMAIN_ID=$(( RANDOM % 100 + 1 ))
export ROS_HOME=$ROS_TMP/ros_home
export ROS_LOG_DIR=$ROS_TMP/ros_log
mkdir -p "$ROS_HOME" "$ROS_LOG_DIR"
echo "run_tests.sh: ROS_DOMAIN_ID=$ROS_DOMAIN_ID ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST ROS_HOME=$ROS_HOME"

cd "$ROOT"
rc=0
"$VENV/bin/python" -m pytest "$@" || rc=$?
if [[ $rc -eq 5 ]]; then
    echo "run_tests.sh: pytest collected no tests (exit 5); treating as failure" >&2
    exit 1
fi
exit $rc
