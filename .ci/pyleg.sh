#!/usr/bin/env bash
# One leg of the Python matrix (called by .ci/run):
#   .ci/pyleg.sh deps  NAME MINOR [CONSTRAINTS]   venv + the test dependencies (network bound:
#                                                 .ci/run starts both legs' deps in the background)
#   .ci/pyleg.sh test  NAME                       build gavision into that venv, run SUBSET
# NAME: oldest (Python 3.10, tests/constraints-oldest.txt: the pyproject lower bounds) or
# newest (Python 3.13, the newest releases pip resolves). torch is not installed there (its
# CPU wheel is on disk for 3.11 only, and an unpinned torch pulls a multi-GB CUDA build):
# torch tests skip one by one, every core suite runs. Only the baseline x86-64 module is
# built there (GAVISION_NATIVE_V3=OFF, half the compile time; GAVISION_NATIVE=baseline so the
# loader does not expect the AVX2 module); the AVX2/FMA module is tested on 3.11.
set -euo pipefail
cd "$(dirname "$0")/.."
cmd=$1 name=$2
venv="${TMPDIR:-/tmp}/gavision-ci-$name"
# core + native parity + contract (the full suite runs on 3.11; test_ransac / test_kernels /
# the front ends / dask / autograd need the extras or torch, or repeat what these cover)
SUBSET="tests/test_algebra.py tests/test_rotor.py tests/test_registration.py
  tests/test_solvers_rigid.py tests/test_absolute_pose.py tests/test_camera.py
  tests/test_integrate.py tests/test_interpolate.py tests/test_ransac_pinned.py
  tests/test_native_build.py tests/test_native_rigid.py tests/test_native_pnp.py
  tests/test_native_ransac.py tests/test_native_rotor.py tests/test_contract.py
  tests/test_reliability.py tests/test_import_graph.py tests/test_public_api.py
  tests/scipy_conformance"
DEPS="numpy array-api-compat scipy pytest hypothesis opencv-contrib-python-headless
  scikit-build-core nanobind ninja cmake"
case "$cmd" in
  deps)
    minor=$3 constraints=${4:-}
    py=$(pyenv versions --bare | grep -E "^${minor//./\\.}\.[0-9]+$" | sort -V | tail -1)
    [ -n "$py" ] || { echo "pyleg: no Python $minor in pyenv" >&2; exit 1; }
    rm -rf "$venv"
    PYENV_VERSION=$py pyenv exec python -m venv "$venv"
    "$venv/bin/python" -m pip install -q --upgrade pip
    if [ -n "$constraints" ]; then
      "$venv/bin/python" -m pip install -q -c "$constraints" $DEPS
    else
      "$venv/bin/python" -m pip install -q --upgrade $DEPS
    fi
    ;;
  test)
    GAVISION_NATIVE_V3=OFF "$venv/bin/python" -m pip install -q --no-build-isolation -e .
    "$venv/bin/python" -c "import sys, numpy, scipy, cv2, array_api_compat as a; print('$name:', sys.version.split()[0], 'numpy', numpy.__version__, 'scipy', scipy.__version__, 'opencv', cv2.__version__, 'array-api-compat', a.__version__)"
    GAVISION_NATIVE=baseline "$venv/bin/python" -m pytest -q -p no:cacheprovider $SUBSET
    ;;
  *) echo "usage: $0 deps|test NAME ..." >&2; exit 2 ;;
esac
