"""What a process of pilevision pays once, before its first frame, kept small.

- :func:`preload_blas`: numba's first call of any compiled kernel (its code loaded from the
  cache included) imports ``scipy.linalg.cython_blas`` to learn that BLAS is there, and
  with it the whole ``scipy.linalg`` package (about 0.15-0.3 s of one core: scipy's
  array-API layer, its docstring parsing); loaded first on its own, the extension module
  is the same one numba then gets, and ``scipy.linalg`` is imported only where it is used.
- :func:`hold_gc` and :func:`settle_gc`: the cyclic garbage collector passes over every
  object the imports made (numba's type registries: hundreds of thousands) again and
  again while they are made, and at the interpreter's exit (0.3 s of a ``pilevision fit``
  of 1.3 s); a command's process holds it during its start-up, freezes those objects
  (:func:`gc.freeze`) once its first frame is done, and freezes all before it exits.
"""

from __future__ import annotations

import gc
import importlib.machinery
import importlib.util
import sys

_BLAS = "scipy.linalg.cython_blas"


def preload_blas() -> bool:
    """Load ``scipy.linalg.cython_blas`` (the extension module alone, not the
    ``scipy.linalg`` package around it) unless it or ``scipy.linalg`` is loaded already;
    returns whether it is loaded. ``scipy.linalg``, imported later, gets it as its
    attribute as an import would give it. Without scipy, or where the module is not found
    where scipy keeps it, nothing is done (numba then imports what it imports)."""
    if _BLAS in sys.modules:
        return True
    if "scipy.linalg" in sys.modules:
        return False
    try:
        scipy = importlib.import_module("scipy")
        folders = [f"{p}/linalg" for p in getattr(scipy, "__path__", ())]
        spec = importlib.machinery.PathFinder.find_spec(_BLAS, folders)
        if spec is None or not isinstance(spec.loader, importlib.machinery.ExtensionFileLoader):
            return False
        module = importlib.util.module_from_spec(spec)
        sys.modules[_BLAS] = module
        try:
            spec.loader.exec_module(module)
        except BaseException:
            del sys.modules[_BLAS]
            raise
    except Exception:                 # pragma: no cover (another scipy layout)
        return False
    sys.meta_path.insert(0, _LinkBlas())
    return True


class _LinkBlas:
    """A meta-path finder for ``scipy.linalg`` alone (then it leaves): the package's spec
    as the other finders make it, its loader's ``exec_module`` also setting the package's
    ``cython_blas`` attribute to the module loaded before it."""

    def find_spec(self, name, path=None, target=None):
        if name != "scipy.linalg":
            return None
        if self in sys.meta_path:
            sys.meta_path.remove(self)
        spec = importlib.machinery.PathFinder.find_spec(name, path, target)
        loader = getattr(spec, "loader", None)
        if loader is None or not hasattr(loader, "exec_module"):
            return spec
        exec_module = loader.exec_module

        def exec_and_link(module):
            blas = sys.modules.get(_BLAS)
            if blas is not None:
                module.cython_blas = blas
            exec_module(module)
        loader.exec_module = exec_and_link
        return spec


#: the collector's first threshold while a process starts: its youngest generation is
#: collected every this many new objects instead of 700 (the imports' objects live on)
START_THRESHOLD = 50_000

_HELD: list = []


def hold_gc() -> None:
    """Collect rarely while this process starts (:data:`START_THRESHOLD`), until
    :func:`settle_gc`. For a process that is a command's (the command line's ``main``, the
    fork server): a library call leaves the collector alone."""
    if not _HELD:
        _HELD.append(gc.get_threshold())
        gc.set_threshold(START_THRESHOLD, 50, 100)


def settle_gc() -> None:
    """After :func:`hold_gc` (else nothing): freeze the objects made so far
    (:func:`gc.freeze`: the collector no longer walks them, nor does the interpreter's
    exit; a fork server's workers share them untouched) and collect as usual again."""
    if _HELD:
        gc.freeze()
        gc.set_threshold(*_HELD.pop())
