"""Optional dependencies of ``bclfilter.colmap``, imported only when a function needs them."""

from __future__ import annotations

import importlib


class MissingExtraError(ImportError):
    """An optional dependency is not installed; the message names the pip command."""


def _require(module: str, extra: str, what: str):
    try:
        return importlib.import_module(module)
    except ImportError as exc:  # the module itself, or a broken install of it
        raise MissingExtraError(
            f"{what} needs the '{module}' package, which could not be imported ({exc}); "
            f'install it with: pip install "bclfilter[{extra}]"') from exc


def require_pycolmap():
    """``pycolmap``, or a ``MissingExtraError`` naming ``pip install "bclfilter[colmap]"``."""
    return _require("pycolmap", "colmap", "bclfilter.colmap")


def require_ray():
    """``ray``, or a ``MissingExtraError`` naming ``pip install "bclfilter[ray]"``."""
    return _require("ray", "ray", "bclfilter.colmap with workers > 0 or a ray_address")
