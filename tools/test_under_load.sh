#!/usr/bin/env bash
# The suite under load (issue #19): run it RUNS times in a row (default 3) while a CPU hog holds one core.
# The hog is one busy-looping process (one core's worth on any machine), bounded by `timeout` and killed at the end
# whatever happens. Each run's result goes to $OUT/run-<k>.log; exit status 0 only if every run passed.
# Usage: tools/test_under_load.sh [RUNS] [pytest args...]   (VENV as for tools/run_tests.sh)
set -uo pipefail

ROOT=$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)
RUNS=${1:-3}
shift || true
OUT=${OUT:-$ROOT/out/test-under-load}
mkdir -p "$OUT"
HOG_LIMIT_S=${HOG_LIMIT_S:-14400}

timeout "$HOG_LIMIT_S" python3 -c 'while True: pass' &
HOG=$!
trap 'kill "$HOG" 2>/dev/null; wait "$HOG" 2>/dev/null' EXIT
echo "test_under_load: CPU hog pid $HOG holds one core (at most ${HOG_LIMIT_S} s); $RUNS runs; logs in $OUT"

failed=0
for k in $(seq 1 "$RUNS"); do
    t0=$(date +%s)
    if "$ROOT/tools/run_tests.sh" -q -p no:cacheprovider "$@" > "$OUT/run-$k.log" 2>&1; then verdict=passed; else
        verdict=FAILED; failed=$((failed + 1)); fi
    echo "test_under_load: run $k/$RUNS $verdict in $(( $(date +%s) - t0 )) s: $(tail -1 "$OUT/run-$k.log")"
    grep -E "^(FAILED|ERROR) " "$OUT/run-$k.log" | sed "s/^/  run $k: /" || true
done
echo "test_under_load: $((RUNS - failed))/$RUNS runs passed"
[[ $failed -eq 0 ]]
