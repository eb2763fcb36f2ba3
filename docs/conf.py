"""Sphinx configuration for gavision's documentation.

Build (from the repository root, after ``bash scripts/build_native.sh`` or an install with
the ``[docs]`` extra)::

    python -m sphinx -W -b html docs docs/_build/html

No network is used: intersphinx is off, MathJax is served by the browser from its CDN only
when a page is viewed (the build itself fetches nothing). The API pages are generated from
``gavision.__all__`` and the ``__all__`` of ``gavision.cv``, ``gavision.colmap`` and
``gavision.dask`` at every build, so a public name cannot be missing from the reference.
"""

from __future__ import annotations

import importlib
import os
import sys
from pathlib import Path

import matplotlib

matplotlib.use("Agg")

DOCS = Path(__file__).resolve().parent
ROOT = DOCS.parent
sys.path.insert(0, str(ROOT))  # gavision and data_synth from the source tree
sys.path.insert(0, str(DOCS / "_ext"))
os.environ.setdefault("PYTHONPATH", str(ROOT))  # for the gallery's sub-processes (Dask)

import gavision  # noqa: E402

project = "gavision"
author = "the gavision developers"
copyright = "the gavision developers"
release = gavision.__version__
version = ".".join(release.split(".")[:2])

extensions = [
    "sphinx.ext.autodoc",
    "sphinx.ext.autosummary",
    "sphinx.ext.mathjax",
    "sphinx.ext.viewcode",
    "sphinx.ext.napoleon",
    "gv_docstrings",
    "myst_parser",
    "sphinx_gallery.gen_gallery",
]

source_suffix = {".rst": "restructuredtext", ".md": "markdown"}
root_doc = "index"
templates_path = ["_templates"]
exclude_patterns = ["_build", "auto_examples/*.ipynb", "auto_examples/*.py",
                    "auto_examples/*.zip", "auto_examples/*.md5", "auto_examples/*.json",
                    "**/*.codeobj.json"]
html_theme = "furo"
html_title = f"gavision {release}"
html_static_path: list[str] = []
pygments_style = "sphinx"

# --- autodoc / autosummary / numpydoc --------------------------------------------------
autosummary_generate = True
autosummary_imported_members = True
autodoc_typehints = "none"  # the numpydoc Parameters sections carry shapes, dtypes, frames
autodoc_member_order = "bysource"
autodoc_default_options = {"undoc-members": False}
# Docstrings are Google style ("Args:", "Returns:") with a few NumPy-style sections; napoleon
# reads both. gv_docstrings (docs/_ext) first turns their plain-text equations into reST.
napoleon_google_docstring = True
napoleon_numpy_docstring = True
napoleon_use_rtype = False
napoleon_use_ivar = True

myst_enable_extensions = ["dollarmath", "amsmath", "colon_fence", "deflist"]
myst_heading_anchors = 3
suppress_warnings = ["myst.xref_missing"]

# --- the gallery ---------------------------------------------------------------------------
sphinx_gallery_conf = {
    "examples_dirs": str(ROOT / "examples" / "gallery"),
    "gallery_dirs": "auto_examples",
    "filename_pattern": r"/plot_",
    "ignore_pattern": r"__init__\.py",
    "download_all_examples": False,
    "remove_config_comments": True,
    "within_subsection_order": "FileNameSortKey",
    "image_scrapers": ("matplotlib",),
    "reset_modules": ("matplotlib",),
    "abort_on_example_error": True,
    "show_memory": False,
    "min_reported_time": 1,
    "plot_gallery": os.environ.get("GAVISION_DOCS_GALLERY", "True"),
}

# --- API pages from __all__ ----------------------------------------------------------------
TOP_SECTIONS: list[tuple[str, list[str]]] = [
    ("Rotors and rigid transforms", ["Rotor", "exp", "log", "Pose", "Similarity"]),
    ("The algebra Cl(3,0)", ["Multivector", "reflect", "GradeError"]),
    ("Interpolation", ["slerp", "Slerp", "RotorSpline", "PoseSpline", "lie_path", "midpoint"]),
    ("Rotor equations", ["integrate_angular_velocity", "integrate_rotor_ode", "frenet_frame",
                         "RotorTrajectory", "FrenetFrame"]),
    ("3D-3D registration", ["estimate_rotation", "estimate_rigid", "refine_rigid",
                            "RotationEstimate", "RigidEstimate"]),
    ("Cameras and absolute pose (PnP)", ["Camera", "as_camera", "estimate_absolute_pose",
                                         "refine_absolute_pose", "AbsolutePoseEstimate"]),
    ("Two-view geometry", ["estimate_relative_pose", "refine_relative_pose",
                           "estimate_homography", "decompose_homography", "estimate_fundamental",
                           "triangulate_points", "RelativePoseEstimate", "HomographyEstimate",
                           "HomographyDecomposition", "FundamentalEstimate", "Triangulation"]),
    ("Robust estimation", ["ransac", "RansacOptions", "RansacReport"]),
    ("Statuses and errors", ["Status", "GavisionError", "ShapeError", "DTypeError",
                             "NonFiniteError", "NotUnitError", "NotInvertibleError",
                             "OptionError"]),
    ("Native core and batches", ["set_num_threads", "get_num_threads", "pad_batch"]),
]

MODULE_PAGES = {
    "gavision.cv": ("gavision.cv: OpenCV drop-ins",
                    "Same arguments, array layouts, dtypes and return values as the ``cv2`` "
                    "functions of the same name; ``retval`` is False where gavision's checks "
                    "fail. See :doc:`/migration/opencv`."),
    "gavision.colmap": ("gavision.colmap: pycolmap drop-ins",
                        "Same signatures and return values as the ``pycolmap`` estimators "
                        "(``None`` on failure, a dict otherwise). See :doc:`/migration/pycolmap`."),
    "gavision.dask": ("gavision.dask: lazy estimators on Dask arrays",
                      "Twins of the batched estimators over ``dask.array`` inputs chunked along "
                      "the batch axis. See :doc:`/dask`."),
}

CONSTANT_TEXT = {
    "__version__": "The package version string.",
    "e1": "Basis vector e1 of Cl(3,0) (a :class:`~gavision.Multivector`).",
    "e2": "Basis vector e2 of Cl(3,0).",
    "e3": "Basis vector e3 of Cl(3,0).",
    "e23": "Unit bivector e2 e3 (the plane whose normal is e1; I e1 = e23).",
    "e31": "Unit bivector e3 e1 (I e2 = e31).",
    "e12": "Unit bivector e1 e2 (I e3 = e12).",
    "I": "The pseudoscalar e1 e2 e3; I² = -1 and I commutes with every element.",
}


def _is_documentable(obj: object) -> bool:
    return isinstance(obj, type) or callable(obj)


def _section(title: str, module: str, names: list[str], objs: dict[str, object]) -> list[str]:
    out = [title, "-" * len(title), "", f".. currentmodule:: {module}", ""]
    callables = [n for n in names if _is_documentable(objs[n])]
    constants = [n for n in names if not _is_documentable(objs[n])]
    if callables:
        out += [".. autosummary::", "   :toctree: generated", "   :nosignatures:", ""]
        out += [f"   {n}" for n in callables] + [""]
    for n in constants:
        value = objs[n]
        text = CONSTANT_TEXT.get(n)
        if text is None:
            text = f"Constant, value ``{value!r}``."
        out += [f".. py:data:: {n}", "", f"   {text}", ""]
    return out


def _write_if_changed(path: Path, text: str) -> None:
    if not path.exists() or path.read_text() != text:
        path.write_text(text)


def write_api_pages() -> None:
    api = DOCS / "api"
    api.mkdir(exist_ok=True)
    objs = {n: getattr(gavision, n) for n in gavision.__all__}
    listed = [n for _, names in TOP_SECTIONS for n in names]
    unknown = sorted(set(listed) - set(objs))
    if unknown:
        raise RuntimeError(f"docs/conf.py lists names not in gavision.__all__: {unknown}")
    rest = [n for n in gavision.__all__ if n not in listed and _is_documentable(objs[n])]
    consts = [n for n in gavision.__all__ if n not in listed and not _is_documentable(objs[n])]
    lines = ["gavision", "========", "", ".. automodule:: gavision", "   :no-members:", ""]
    for title, names in TOP_SECTIONS:
        lines += _section(title, "gavision", names, objs)
    if rest:
        lines += _section("Other functions and classes", "gavision", rest, objs)
    lines += _section("Constants", "gavision", consts, objs)
    _write_if_changed(api / "gavision.rst", "\n".join(lines))

    for modname, (title, blurb) in MODULE_PAGES.items():
        mod = importlib.import_module(modname)
        mobjs = {n: getattr(mod, n) for n in mod.__all__}
        lines = [title, "=" * len(title), "", f".. module:: {modname}", "", blurb, ""]
        names = list(mod.__all__)
        lines += _section("Functions and classes", modname,
                          [n for n in names if _is_documentable(mobjs[n])], mobjs)
        consts = [n for n in names if not _is_documentable(mobjs[n])]
        if consts:
            lines += _section("Constants", modname, consts, mobjs)
        _write_if_changed(api / f"{modname}.rst", "\n".join(lines))


write_api_pages()
