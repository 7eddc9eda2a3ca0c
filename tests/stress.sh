#!/usr/bin/env bash
# Runs the test suite N times in a row and stops at the first red run; with --hog, a CPU hog
# (stress-ng, or a Python busy loop where stress-ng is missing) keeps every core busy meanwhile.
#
#   bash tests/stress.sh                      # 5 runs of the default suite, then 2 more under a hog
#   bash tests/stress.sh --runs 3 --hog-runs 0 -- tests/hardware -n 2
#
# Everything after "--" goes to pytest (default: the README's command, `-n 2`). Each run's
# closing lines and wall time are printed; the exit code is the first failing run's.
set -uo pipefail
cd "$(dirname "$0")/.."
runs=5
hog_runs=2
python=${PYTHON:-python}
while [ $# -gt 0 ]; do
  case "$1" in
    --runs) runs=$2; shift 2 ;;
    --hog-runs) hog_runs=$2; shift 2 ;;
    --) shift; break ;;
    *) echo "stress.sh: unknown option $1 (use --runs N, --hog-runs N, -- PYTEST ARGS)" >&2; exit 2 ;;
  esac
done
pytest_args=("$@")
[ ${#pytest_args[@]} -eq 0 ] && pytest_args=(-n 2)
cores=$(nproc)
hog_pids=()

start_hog() {
  if command -v stress-ng >/dev/null; then
    stress-ng --cpu "$cores" --timeout 2h --quiet &
    hog_pids+=($!)
  else
    for _ in $(seq "$cores"); do
      "$python" -c "while True: pass" &
      hog_pids+=($!)
    done
  fi
}

stop_hog() {
  for pid in "${hog_pids[@]}"; do kill "$pid" 2>/dev/null; wait "$pid" 2>/dev/null; done
  hog_pids=()
}
trap stop_hog EXIT

run_once() {  # $1: label
  local t0 rc log
  log=$(mktemp)
  t0=$(date +%s)
  "$python" -m pytest "${pytest_args[@]}" >"$log" 2>&1
  rc=$?
  echo "== $1: exit $rc in $(( $(date +%s) - t0 )) s: $(tail -n 1 "$log")"
  if [ $rc -ne 0 ]; then
    tail -n 40 "$log"
    rm -f "$log"
    exit $rc
  fi
  rm -f "$log"
}

for i in $(seq "$runs"); do run_once "run $i/$runs"; done
if [ "$hog_runs" -gt 0 ]; then
  start_hog
  for i in $(seq "$hog_runs"); do run_once "run $i/$hog_runs with a CPU hog on $cores cores"; done
  stop_hog
fi
echo "stress.sh: all $((runs + hog_runs)) runs green"
