#!/usr/bin/env bash
# VNN-COMP: run_instance.sh v1 CATEGORY ONNX VNNLIB RESULTS TIMEOUT
# Writes RESULTS atomically: first line sat|unsat|timeout|unknown|error, for sat the
# counterexample ((X_0 v) ... (Y_0 v) ...). The engine gets TIMEOUT minus the time already
# spent; a hard `timeout` guard kills a run that overstays and then writes `timeout`; a checker
# that dies without writing RESULTS (a crash) leaves `error` there, so a result file always exists.
set -u
STARTED=$(date +%s.%N)
. "$(dirname "${BASH_SOURCE[0]}")/_common.sh"
if [ "$#" -ne 6 ]; then
    echo "usage: run_instance.sh v1 CATEGORY ONNX VNNLIB RESULTS TIMEOUT" >&2
    exit 2
fi
check_version "$1"
ONNX=$3 VNNLIB=$4 RESULTS=$5 TIMEOUT=$6
GUARD=$(awk -v t="$TIMEOUT" 'BEGIN { if (t ~ /^[0-9.eE+]+$/ && t + 0 > 0) print t + 5; else exit 1 }') || {
    echo "run_instance.sh: TIMEOUT must be a number of seconds, got '$TIMEOUT'" >&2; exit 2; }
rm -f "$RESULTS"
timeout -k 2 "$GUARD" "$PY" -m checker.vnncomp run "$ONNX" "$VNNLIB" "$RESULTS" "$TIMEOUT" \
    --started "$STARTED" --device "${CHECKER_DEVICE:-cpu}"
rc=$?
if [ "$rc" -eq 124 ] || [ "$rc" -eq 137 ]; then
    if [ ! -s "$RESULTS" ]; then
        TMP="$RESULTS.tmp.$$"
        echo timeout > "$TMP" && mv -f "$TMP" "$RESULTS"
    fi
    exit 0
fi
if [ ! -s "$RESULTS" ]; then
    # the adaptor writes every verdict and `error` for bad input; no file here means it died
    # (a crash, a signal): the competition still gets a result, and the status says why
    TMP="$RESULTS.tmp.$$"
    echo error > "$TMP" && mv -f "$TMP" "$RESULTS"
    echo "run_instance.sh: the checker exited with status $rc without a result; wrote error" >&2
    [ "$rc" -eq 0 ] && rc=1
fi
exit "$rc"
