"""Sphinx configuration of the API reference (``make docs``: HTML in ``docs/_build/html``)."""
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT))   # this checkout's package, before any installed copy

import ks_torchrl  # noqa: E402
from sphinx.util.inspect import signature as signature_of, stringify_signature  # noqa: E402

project = "ks_torchrl"
author = "ks_torchrl developers"
copyright = "ks_torchrl developers"
release = version = ks_torchrl.__version__

extensions = ["sphinx.ext.autodoc", "sphinx.ext.napoleon", "sphinx.ext.mathjax", "sphinx.ext.viewcode"]

# The docstrings are Google style ("Examples:"); attributes as fields, so a dataclass's fields
# documented in its docstring are not documented twice.
napoleon_google_docstring = True
napoleon_numpy_docstring = False
napoleon_use_ivar = True
autodoc_default_options = {"members": True, "member-order": "bysource", "show-inheritance": True}
autodoc_preserve_defaults = True   # defaults as written (RECIPE_DIR, not this machine's path)
autoclass_content = "class"
# TorchRL and TensorDict bases bring many members of their own; a page lists what this package defines.
autodoc_inherit_docstrings = False

html_theme = "furo"
html_title = f"ks_torchrl {release}"
exclude_patterns = ["_build"]


def init_signature(app, what, name, obj, options, signature, return_annotation):
    """A class's signature from its own ``__init__``, short type names: TorchRL's env metaclass
    and TensorDict's modules (a ``__new__(*args, **kwargs)``) otherwise show ``(*args, **kwargs)``,
    and a dataclass its annotations as quoted strings."""
    if what != "class":
        return None
    init = next((vars(c)["__init__"] for c in obj.__mro__
                 if c.__module__.startswith("ks_torchrl.") and "__init__" in vars(c)), None)
    if init is None:
        return None
    sig = signature_of(init)
    params = list(sig.parameters.values())[1:]   # without self
    return stringify_signature(sig.replace(parameters=params), show_return_annotation=False,
                               unqualified_typehints=True), None


def setup(app):
    app.connect("autodoc-process-signature", init_signature)
