"""Imported by the process executor's fork server before it forks the workers: the
per-frame stages and their compiled kernels are loaded there once, not in every worker."""

from . import pipeline  # noqa: F401
from ._kernels import warm

warm()
