#!/usr/bin/env bash
# VNN-COMP: prepare_instance.sh v1 CATEGORY ONNX VNNLIB
# Untimed preparation: parses the property (a malformed or unsupported one fails here, exit 1)
# and converts the network once into the checker's cache (keyed by the file's SHA-256), so that
# run_instance.sh needs neither `import onnx` nor the conversion.
set -u
. "$(dirname "${BASH_SOURCE[0]}")/_common.sh"
if [ "$#" -ne 4 ]; then
    echo "usage: prepare_instance.sh v1 CATEGORY ONNX VNNLIB" >&2
    exit 2
fi
check_version "$1"
"$PY" -m checker.vnncomp prepare "$3" "$4" || exit 1
exit 0
