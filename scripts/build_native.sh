#!/usr/bin/env bash
# Build the native modules in place (gavision/_native_*.so) for work in a source tree
# without `pip install -e .` (e.g. several git worktrees at once). Incremental: reruns
# only recompile what changed. Usage: bash scripts/build_native.sh [extra cmake -D args]
set -euo pipefail
cd "$(dirname "$0")/.."
py=${PYTHON:-python}
cmake -S . -B build/inplace -G Ninja -DCMAKE_BUILD_TYPE=Release \
  -DSKBUILD_PROJECT_NAME=gavision \
  -Dnanobind_DIR="$($py -m nanobind --cmake_dir)" \
  -DPython_EXECUTABLE="$(command -v $py)" "$@" >/dev/null
cmake --build build/inplace
for f in build/inplace/_native_*.so; do cp -f "$f" gavision/; done
