"""The README's "Interop and export" Python blocks run as they stand, in order, offline (a
subprocess that exports the network: marked slow)."""

import os
import re
import subprocess
import sys
from pathlib import Path

import pytest

README = Path(__file__).resolve().parents[1] / "README.md"
NAMES = ["setup", "torch", "matchers", "pose", "export"]


def _snippets() -> dict:
    blocks = re.findall(r"```python\n# readme-snippet: (\w+)\n(.*?)```", README.read_text(),
                        flags=re.S)
    return dict(blocks)


def test_the_snippets_are_there():
    assert list(_snippets()) == NAMES


@pytest.mark.slow
def test_the_snippets_run(tmp_path):
    code = "\n".join(f"# --- {name}\n{body}" for name, body in _snippets().items())
    code += "\nprint('README snippets ran')\n"
    env = dict(os.environ, OMP_NUM_THREADS="1")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         timeout=600, cwd=tmp_path, env=env)
    assert out.returncode == 0, out.stderr[-3000:]
    assert "README snippets ran" in out.stdout
