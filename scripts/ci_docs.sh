#!/usr/bin/env bash
# Documentation CI: install the [docs] extra, then ruff, mypy, the doctests (docstrings and
# the doctested pages) and the Sphinx build with warnings as errors (gallery included).
# Run from anywhere: bash scripts/ci_docs.sh. Assumes gavision is importable (pip install -e
# ., as .ci/run does, or an in-place build with PYTHONPATH set); about 4-5 minutes on 2 cores.
set -euo pipefail
cd "$(dirname "$0")/.."
export MPLBACKEND=Agg PYTHONPATH="$PWD${PYTHONPATH:+:$PYTHONPATH}"
step() { printf '\n== %s (%s)\n' "$1" "$(date +%T)"; }

step "install the [docs] extra"
if [ "${GAVISION_DOCS_SKIP_INSTALL:-0}" != 1 ]; then
  # the extra's packages only (gavision itself is installed, or on PYTHONPATH)
  python - <<'PY' > /tmp/gavision_docs_reqs.txt
import tomllib
print("\n".join(tomllib.load(open("pyproject.toml", "rb"))["project"]["optional-dependencies"]["docs"]))
PY
  python -m pip install -q -r /tmp/gavision_docs_reqs.txt
fi

step "ruff"
ruff check .

step "mypy (in the background, reported below)"
mkdir -p build
mypy > build/mypy.log 2>&1 &
mypy_pid=$!

step "doctests: docstrings"
python -m pytest -q -p no:cacheprovider --import-mode=importlib --doctest-modules gavision

step "doctests: primer, conventions, migration guides"
python -m pytest -q -p no:cacheprovider --doctest-glob="*.md" -o doctest_optionflags=ELLIPSIS \
  docs/primer.md docs/conventions.md docs/migration

step "sphinx -W (API reference and gallery)"
rm -rf docs/_build docs/api/generated docs/auto_examples
python -m sphinx -W -q -b html docs docs/_build/html
test -f docs/_build/html/index.html
python - <<'PY'
# every public name has its API entry in the built site
import importlib
from pathlib import Path
html = Path("docs/_build/html/api")
missing = []
for modname in ("gavision", "gavision.cv", "gavision.colmap", "gavision.dask"):
    mod = importlib.import_module(modname)
    page = (html / f"{modname}.html").read_text()
    for name in mod.__all__:
        obj = getattr(mod, name)
        documented = (html / "generated" / f"{modname}.{name}.html").exists() if (
            isinstance(obj, type) or callable(obj)) else f'id="{modname}.{name}"' in page
        if not documented:
            missing.append(f"{modname}.{name}")
print(f"API reference: {'all public names present' if not missing else missing}")
raise SystemExit(1 if missing else 0)
PY
n_png=$(find docs/_build/html/_images -name 'sphx_glr_plot_*.png' | wc -l)
echo "gallery figures: $n_png"
test "$n_png" -ge 7
step "mypy"
rc=0; wait "$mypy_pid" || rc=$?
cat build/mypy.log
test "$rc" -eq 0
step "docs CI passed"
