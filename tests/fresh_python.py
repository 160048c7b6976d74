"""Python code run in an interpreter of its own: what a fresh process imports, or code that must
fail (time out) rather than hang the suite."""

from __future__ import annotations

import subprocess
import sys


def python_stdout(code: str, timeout: float = 120) -> str:
    """The standard output of ``python -c code``; the test fails with its stderr when it exits non-zero."""
    result = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=timeout)
    assert result.returncode == 0, result.stderr
    return result.stdout
