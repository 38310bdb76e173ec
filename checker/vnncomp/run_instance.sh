#!/usr/bin/env bash
# VNN-COMP: run_instance.sh v1 CATEGORY ONNX VNNLIB RESULTS TIMEOUT
# Writes RESULTS atomically: first line sat|unsat|timeout|unknown|error, for sat the
# counterexample ((X_0 v) ... (Y_0 v) ...). The engine gets TIMEOUT minus the time already
# spent; a hard `timeout` guard kills a run that overstays and then writes `timeout`; a checker
# that dies without writing RESULTS (a crash) leaves `error` there, so a result file always exists.
# A run that cannot start (interface version other than v1; TIMEOUT not a finite number of
# seconds > 0) prints one line, writes `error` when RESULTS's folder is writable and exits 2:
# the organisers' harness scores a non-zero exit as `error` whatever the file holds, and a
# reader of the file alone sees the same word instead of an earlier run's result.
set -u
STARTED=$(date +%s.%N)
. "$(dirname "${BASH_SOURCE[0]}")/_common.sh"
if [ "$#" -ne 6 ]; then
    echo "usage: run_instance.sh v1 CATEGORY ONNX VNNLIB RESULTS TIMEOUT" >&2
    exit 2
fi
ONNX=$3 VNNLIB=$4 RESULTS=$5 TIMEOUT=$6

# write_word WORD: RESULTS := WORD, atomically (temp file then rename), if RESULTS can be written
write_word() {
    local dir
    dir=$(dirname -- "$RESULTS")
    [ -n "$RESULTS" ] && [ ! -d "$RESULTS" ] && [ -d "$dir" ] && [ -w "$dir" ] || return 1
    local tmp="$RESULTS.tmp.$$"
    { echo "$1" > "$tmp" && mv -f -- "$tmp" "$RESULTS"; } 2>/dev/null || { rm -f -- "$tmp"; return 1; }
}

# cannot_start MESSAGE: one line on stderr, `error` in RESULTS, exit 2
cannot_start() {
    echo "run_instance.sh: $1" >&2
    write_word error
    exit 2
}

[ "$1" = "v1" ] || cannot_start "expected interface version v1, got '${1:0:24}' (fix: call it as run_instance.sh v1 ...)"
# ASCII decimal only (no sign, no nan/inf, no hex); > 0 and at most 1e9 s (checker.options.MAX_SECONDS)
GUARD=$(awk -v t="$TIMEOUT" 'BEGIN {
    if (t ~ /^([0-9]+\.?[0-9]*|\.[0-9]+)([eE][+-]?[0-9]+)?$/ && t + 0 > 0 && t + 0 <= 1e9)
        print t + 5; else exit 1 }') ||
    cannot_start "TIMEOUT must be a finite number of seconds > 0, got '${TIMEOUT:0:24}' (fix: pass the instance's timeout from instances.csv, e.g. 60)"
[ -n "$RESULTS" ] && [ ! -d "$RESULTS" ] ||
    cannot_start "$RESULTS: RESULTS is a folder or empty (fix: pass the path of a result file, e.g. out/result.txt)"
rm -f -- "$RESULTS"
timeout -k 2 "$GUARD" "$PY" -m checker.vnncomp run "$ONNX" "$VNNLIB" "$RESULTS" "$TIMEOUT" \
    --started "$STARTED" --device "${CHECKER_DEVICE:-cpu}"
rc=$?
if [ "$rc" -eq 124 ] || [ "$rc" -eq 137 ]; then
    [ -s "$RESULTS" ] || write_word timeout
    exit 0
fi
if [ ! -s "$RESULTS" ]; then
    # the adaptor writes every verdict and `error` for bad input; no file here means it died
    # (a crash, a signal): the competition still gets a result, and the status says why
    write_word error
    echo "run_instance.sh: the checker exited with status $rc without a result; wrote error" >&2
    [ "$rc" -eq 0 ] && rc=1
fi
exit "$rc"
