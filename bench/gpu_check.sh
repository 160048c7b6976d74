#!/usr/bin/env bash
# Everything this project needs measured on a GPU, in one call: under 8 minutes on one
# H100-class card, from a machine that has nothing but this repository and a Python >= 3.11.
#
#   bench/gpu_check.sh [--out FILE.json]        # the GPU (default FILE: gpu_check.json)
#   bench/gpu_check.sh --dry-run --out FILE     # the CPU at tiny sizes (tests/test_gpu_check.py)
#
# 1. Python: $PYTHON if it already imports the project and its dependencies, else the repository's
#    .venv (`make install`) if it does, else a new virtual environment ($GPU_CHECK_VENV, default
#    .venv-gpu) with the system's site packages visible (a CUDA build of torch already on the
#    machine is used as it is) and the project installed into it from pyproject.toml. pip takes
#    what is missing from its index, or from a folder of wheels: PIP_FIND_LINKS=DIR PIP_NO_INDEX=1.
# 2. bench/gpu_check.py: device, model throughput, training step, whole run, into one JSON file
#    written after each section (see its docstring), then a table. The measurements stop at
#    GPU_CHECK_LIMIT seconds from the start (default 470, install included); what was measured
#    by then is in the file and printed.
set -euo pipefail

ROOT=$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)
START=$SECONDS
LIMIT=${GPU_CHECK_LIMIT:-470}
OUT=gpu_check.json
args=("$@")
for ((i = 0; i < ${#args[@]}; i++)); do
    case ${args[i]} in
        --out) OUT=${args[i + 1]:-} ;;
        --out=*) OUT=${args[i]#--out=} ;;
        -h | --help) sed -n '2,16p' "$0" | sed 's/^# \{0,1\}//'; exit 0 ;;
    esac
done

NEEDS="import sys; assert sys.version_info >= (3, 11), sys.version
import torch, torchvision, cv2, pycocotools, scipy, joblib, click, tqdm, PIL
import vis_annotate.pipelines, insta_dm"

works() { [ -x "$1" ] && (cd "$ROOT" && "$1" -c "$NEEDS") >/dev/null 2>&1; }

PY=""
for candidate in "${PYTHON:-}" "$ROOT/.venv/bin/python" "${GPU_CHECK_VENV:-$ROOT/.venv-gpu}/bin/python"; do
    if [ -n "$candidate" ] && works "$(command -v "$candidate" || true)"; then
        PY=$(command -v "$candidate")
        break
    fi
done
if [ -z "$PY" ]; then
    VENV=${GPU_CHECK_VENV:-$ROOT/.venv-gpu}
    BASE=${PYTHON:-python3}
    echo "gpu_check: installing the project into $VENV (from $ROOT/pyproject.toml)"
    "$BASE" -c 'import sys; sys.exit(sys.version_info < (3, 11))' ||
        { echo "gpu_check: $BASE is Python $("$BASE" -V 2>&1); the project needs >= 3.11 (set PYTHON)" >&2; exit 2; }
    [ -x "$VENV/bin/python" ] || "$BASE" -m venv --system-site-packages "$VENV"
    pip=("$VENV/bin/python" -m pip install --quiet --disable-pip-version-check)
    # Without a network, building the project in an isolated environment would need setuptools
    # from the index: use the one installed when it is recent enough (pyproject's license field).
    if "$VENV/bin/python" -c 'import setuptools, sys; sys.exit(int(setuptools.__version__.split(".")[0]) < 77)' 2>/dev/null; then
        pip+=(--no-build-isolation)
    fi
    "${pip[@]}" -e "$ROOT" ||
        { echo "gpu_check: pip could not install the project (no network? PIP_FIND_LINKS=DIR PIP_NO_INDEX=1)" >&2; exit 2; }
    works "$VENV/bin/python" ||
        { echo "gpu_check: $VENV/bin/python still cannot import the project and its dependencies" >&2; exit 2; }
    PY=$VENV/bin/python
fi
echo "gpu_check: $PY ($("$PY" -V 2>&1)), $((SECONDS - START)) s to set up"

LEFT=$((LIMIT - (SECONDS - START)))
if [ "$LEFT" -lt 60 ]; then
    echo "gpu_check: only $LEFT s left of GPU_CHECK_LIMIT=$LIMIT after the set-up" >&2
    exit 2
fi
status=0
# SIGINT first: Python stops where it is and the sections measured so far stay in the file.
timeout --signal=INT --kill-after=15 "$LEFT" "$PY" "$ROOT/bench/gpu_check.py" "${args[@]}" || status=$?
if [ "$status" -eq 124 ]; then
    echo "gpu_check: stopped at GPU_CHECK_LIMIT=$LIMIT s; what was measured by then:" >&2
    "$PY" "$ROOT/bench/gpu_check.py" --table "$OUT" || true
fi
exit "$status"
