"""insta-dm train's configuration: its own module (read without the training loop), every default in one place."""

from __future__ import annotations

import subprocess
import sys


def test_predict_does_not_import_the_training_loop():
    code = "import sys, insta_dm.predict, insta_dm.cli; print('insta_dm.train' in sys.modules)"
    result = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert result.returncode == 0, result.stderr
    assert result.stdout.strip() == "False"
