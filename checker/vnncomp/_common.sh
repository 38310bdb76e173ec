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
# One process per instance on small dense matmuls: BLAS threads cost more than they gain
# (measured: 4 instances 5.0 s with one thread vs 30.4 s with the default on 2 busy cores).
export OPENBLAS_NUM_THREADS="${OPENBLAS_NUM_THREADS:-1}" OMP_NUM_THREADS="${OMP_NUM_THREADS:-1}"

check_version() {
    if [ "$1" != "v1" ]; then
        echo "$(basename "$0"): expected interface version v1, got '$1'" >&2
        exit 2
    fi
}
