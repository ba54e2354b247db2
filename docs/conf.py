"""Sphinx configuration: ``python -m sphinx -W --keep-going -b html docs docs/_build/html``."""

import os
import shutil
import sys
from pathlib import Path

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE / "_ext"))
sys.path.insert(0, str(HERE.parent))
os.environ.setdefault("MPLBACKEND", "agg")

import pilevision  # noqa: E402

project = "pilevision"
author = "the pilevision developers"
copyright = "the pilevision developers"
release = version = pilevision.__version__

extensions = [
    "sphinx.ext.autodoc",
    "sphinx.ext.autosummary",
    "sphinx.ext.viewcode",
    "numpydoc",
    "sphinx_gallery.gen_gallery",
    "pv_docs",
]

exclude_patterns = ["_build", "**.ipynb_checkpoints", "auto_examples/*.ipynb",
                    "auto_examples/*.py", "auto_examples/*.zip", "auto_examples/*.json",
                    "auto_examples/*.md5"]
templates_path = ["_templates"]
default_role = "literal"
smartquotes = False  # keep "--angle" and quotes as the terminal shows them

# API pages: one per public name, from each subpackage's __all__, generated afresh at every
# build (a stale page of a name that moved would be an orphan, and so a warning)
shutil.rmtree(HERE / "reference" / "api", ignore_errors=True)
autosummary_generate = True
autosummary_ignore_module_all = False
autosummary_imported_members = False
#: the subpackages whose __all__ the API pages list (docs/reference/api.rst)
API_MODULES = ["pilevision.io", "pilevision.calibrate", "pilevision.profile", "pilevision.fit",
               "pilevision.batch", "pilevision.growth", "pilevision.report",
               "pilevision.synth", "pilevision.flags", "pilevision.tables"]


def _homes():
    """Each top-level name that a subpackage also exports -> its name there: the top-level
    page links to that page instead of documenting the object twice."""
    import importlib

    homes = {}
    for name in pilevision.__all__:
        obj = getattr(pilevision, name)
        for mod_name in API_MODULES:
            mod = importlib.import_module(mod_name)
            if name in getattr(mod, "__all__", ()) and getattr(mod, name) is obj:
                homes[name] = f"{mod_name}.{name}"
                break
    return homes


autosummary_context = {"homes": _homes()}
autodoc_default_options = {"member-order": "bysource"}
autodoc_typehints = "none"
autodoc_mock_imports = []

# numpydoc: rendering only (its validation off: the docstrings are numpydoc in spirit,
# not all strict)
numpydoc_show_class_members = False
numpydoc_class_members_toctree = False
numpydoc_validation_checks = set()
numpydoc_xref_param_type = False

sphinx_gallery_conf = {
    "examples_dirs": str(HERE.parent / "examples"),
    "gallery_dirs": "auto_examples",
    "filename_pattern": r"/plot_",
    "run_stale_examples": True,
    "abort_on_example_error": True,
    "backreferences_dir": None,
    "download_all_examples": False,
    "write_computation_times": False,
    "show_memory": False,
    "image_scrapers": ("matplotlib",),
    "remove_config_comments": True,
    "within_subsection_order": "FileNameSortKey",
}

html_theme = "alabaster"
html_title = f"pilevision {version}"
html_static_path = ["_static"]
html_css_files = ["pilevision.css"]
html_theme_options = {
    "description": "Surface profiles, BCRE fits and v(H) tables from images of 2D "
                   "granular piles",
    "page_width": "1100px",
    "sidebar_width": "240px",
    "fixed_sidebar": True,
    "show_relbars": True,
}
html_sidebars = {"**": ["about.html", "navigation.html", "searchbox.html"]}
html_show_sourcelink = False
