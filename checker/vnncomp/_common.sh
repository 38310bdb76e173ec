# Shared by the VNN-COMP scripts: locate the project and its Python (sourced, not run).
HERE=$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)
ROOT=$(cd "$HERE/../.." && pwd)
if [ -n "${CHECKER_PYTHON:-}" ]; then
    PY=$CHECKER_PYTHON
elif [ -x "$ROOT/.venv/bin/python" ]; then
    PY=$ROOT/.venv/bin/python
else
    PY=python3
fi
export PYTHONPATH="$ROOT${PYTHONPATH:+:$PYTHONPATH}"

check_version() {
    if [ "$1" != "v1" ]; then
        echo "$(basename "$0"): expected interface version v1, got '$1'" >&2
        exit 2
    fi
}
