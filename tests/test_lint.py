"""The code stays within the linter's rules (pyproject.toml [tool.ruff]: pyflakes, pycodestyle, 130 columns)."""

import shutil
import subprocess
import sys
from pathlib import Path

import pytest

pytestmark = pytest.mark.fast  # make test-fast: this module's tests are all quick

ROOT = Path(__file__).resolve().parents[1]


def test_ruff_finds_nothing():
    ruff = shutil.which("ruff") or str(Path(sys.executable).parent / "ruff")
    if not Path(ruff).exists():
        pytest.fail("ruff is part of the test extra (pyproject.toml); install it with pip install -e '.[test]'")
    res = subprocess.run([ruff, "check", "--no-cache", "mjx_biped", "tests", "scripts"], cwd=ROOT,
                         capture_output=True, text=True)
    assert res.returncode == 0, res.stdout + res.stderr
