"""Import a benchmark script (``benchmarks/<name>.py``, not a package module) for its tests."""

from __future__ import annotations

import contextlib
import importlib.util
import sys
from pathlib import Path

BENCHMARKS = Path(__file__).resolve().parents[2] / "benchmarks"


@contextlib.contextmanager
def benchmark_script(name: str):
    """The module of ``benchmarks/<name>.py``, registered in ``sys.modules`` while in use (so
    its dataclasses and pickling resolve) and removed afterwards."""
    spec = importlib.util.spec_from_file_location(f"bcl_script_{name}", BENCHMARKS / f"{name}.py")
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module
    try:
        spec.loader.exec_module(module)
        yield module
    finally:
        sys.modules.pop(spec.name, None)
