#!/usr/bin/env bash
# VNN-COMP: install_tool.sh v1
# Builds the project's virtual environment from its pinned requirements (`make venv`: CPU torch,
# numpy, onnx, onnxruntime, highspy, ...) and checks that the checker imports.
set -euo pipefail
. "$(dirname "${BASH_SOURCE[0]}")/_common.sh"
[ "$#" -eq 1 ] || { echo "usage: install_tool.sh v1" >&2; exit 2; }
check_version "$1"
make -C "$ROOT" venv
"$ROOT/.venv/bin/python" -c "import checker.cli, checker.verify, checker.vnncomp" \
    && echo "checker installed in $ROOT/.venv"
