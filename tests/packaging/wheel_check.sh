#!/usr/bin/env bash
# The wheel check: koopjax as a user gets it. Builds the wheel from the working tree, installs
# it into a fresh virtual environment outside the checkout (no system site-packages, no
# PYTHONPATH), and from an empty directory runs
#   koopjax reproduce --quick     (REPORT.md must carry the paper's numbers)
#   koopjax grasp --quick         (the success table must carry the paper's row)
#   koopjax import + evaluate     (a real third-party log, the FASTER slice of tests/data,
#                                  with no --config: the generic config)
# and prints the time of each phase.
#
# Usage: tests/packaging/wheel_check.sh [WORKDIR]      (WORKDIR: outside the checkout; default a
#        new temporary directory, removed on success unless KOOPJAX_KEEP=1)
# Environment:
#   PYTHON               interpreter for the venv (default python3)
#   KOOPJAX_WHEELHOUSE   cache of dependency wheels (default ~/.cache/koopjax/wheelhouse): the
#                        install first tries it alone (--no-index); only when that fails are the
#                        missing wheels downloaded into it, so a repeated run downloads nothing
#   KOOPJAX_QUICK_FLAGS  extra flags for reproduce (e.g. --one-core)
# Takes about 15 minutes on a loaded 2-core machine with the wheelhouse filled (install 2.5 min,
# reproduce --quick 9 min); the first run also downloads about 250 MB of wheels.
set -euo pipefail

ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/../.." && pwd)"
PY="${PYTHON:-python3}"
HOUSE="${KOOPJAX_WHEELHOUSE:-$HOME/.cache/koopjax/wheelhouse}"
WORK="${1:-$(mktemp -d "${TMPDIR:-/tmp}/koopjax-wheel.XXXXXX")}"
mkdir -p "$WORK" "$HOUSE"
WORK="$(cd "$WORK" && pwd)"
case "$WORK/" in "$ROOT"/*) echo "wheel_check: $WORK is inside the checkout $ROOT; use a folder outside it" >&2; exit 2;; esac
LOGS="$WORK/logs"
mkdir -p "$LOGS"
TIMES=()

phase() {  # phase NAME CMD...: runs CMD with its output in $LOGS/NAME.log, records its wall time
  local name="$1"; shift
  local t0 t1
  t0=$(date +%s.%N)
  if ! "$@" >"$LOGS/$name.log" 2>&1; then
    echo "wheel_check: $name FAILED; last lines of $LOGS/$name.log:" >&2
    tail -n 40 "$LOGS/$name.log" >&2
    exit 1
  fi
  t1=$(date +%s.%N)
  TIMES+=("$name $(awk -v a="$t0" -v b="$t1" 'BEGIN{printf "%.0f", b-a}') s")
  echo "wheel_check: $name ok (${TIMES[-1]#* })"
}

fail() { echo "wheel_check: $*" >&2; exit 1; }

# --- 1. the source as committed or staged (no build outputs of the checkout), then the wheel ---
rm -rf "$WORK/src" "$WORK/dist" "$WORK/venv" "$WORK/run"
mkdir -p "$WORK/src" "$WORK/run"
(cd "$ROOT" && git ls-files -z --cached --others --exclude-standard \
   | tar --null --ignore-failed-read -T - -cf -) | tar -xf - -C "$WORK/src"
phase venv "$PY" -m venv "$WORK/venv"
VPY="$WORK/venv/bin/python"
grep -q "include-system-site-packages = false" "$WORK/venv/pyvenv.cfg" || fail "the venv sees system site-packages"
phase wheel "$VPY" -m pip wheel --no-deps -w "$WORK/dist" "$WORK/src"
WHEEL="$(ls "$WORK"/dist/koopjax-*.whl)"

# --- 2. install: the wheelhouse alone first, download only what it lacks --------------------
install_offline() { "$VPY" -m pip install --no-index --find-links "$HOUSE" "$WHEEL"; }
fill_house() { "$VPY" -m pip download -d "$HOUSE" "$WHEEL" && rm -f "$HOUSE"/koopjax-*.whl; }
if ! install_offline >"$LOGS/install_try.log" 2>&1; then
  phase download fill_house
fi
phase install install_offline

# --- 3. from an empty directory, with nothing of the checkout importable ---------------------
cd "$WORK/run"
unset PYTHONPATH
export MPLBACKEND=Agg
KJ="$WORK/venv/bin/koopjax"
where="$("$VPY" -c 'import koopjax, pathlib; print(pathlib.Path(koopjax.__file__).resolve())')"
case "$where" in "$WORK/venv/"*) ;; *) fail "koopjax imports from $where, not from the installed wheel";; esac
case "$where" in "$ROOT"/*) fail "koopjax imports from the checkout ($where)";; esac
[ -z "$(ls -A "$WORK/run")" ] || fail "the run directory is not empty"

# shellcheck disable=SC2086
phase reproduce "$KJ" reproduce --quick --quiet --out rep ${KOOPJAX_QUICK_FLAGS:-}
report=rep/REPORT.md
[ -f "$report" ] || fail "reproduce wrote no $report"
grep -q "Paper reference missing" "$report" && fail "$report says the paper reference is missing"
grep -q "^Paper reference: " "$report" || fail "$report does not name the paper reference it used"
grep -q "paper (online ACD-EDMD, real rig)" "$report" || fail "$report has no paper row in Table III"
grep -q "| paper: finger 1 / 2 / 3" "$report" || fail "$report has no paper column in Table I"

phase grasp "$KJ" grasp --quick --out grasp
grep -q "paper (online ACD-EDMD, real rig)" grasp/table.md || fail "grasp/table.md has no paper row"

FASTER="$ROOT/tests/data/faster_slice.csv"
if [ -f "$FASTER" ]; then
  cp "$FASTER" faster.csv
  phase import "$KJ" import faster.csv --out faster --time t --states y,d --inputs u
  # the generic config as shipped, except fewer LSTM Adam steps (the install is under test here)
  phase evaluate "$KJ" evaluate --data faster --out faster_eval --quiet --config.lstm.num_steps=20
  for f in generic_offline.json generic_online.json generic_summary.md; do
    [ -f "faster_eval/$f" ] || fail "the generic evaluation wrote no faster_eval/$f"
  done
else
  phase evaluate "$KJ" evaluate --data rep/data/online/raw --config errorbars --out eval --quiet \
    --config.n_t=3 --config.methods=acd_edmd,persistence
fi

summary="$(printf '%s, ' "${TIMES[@]}")"
echo "wheel_check: passed ($WHEEL into $WORK/venv; ${summary%, })"
if [ -z "${1:-}" ] && [ "${KOOPJAX_KEEP:-0}" != 1 ]; then
  cd / && rm -rf "$WORK"
fi
