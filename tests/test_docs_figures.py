"""The figures docs/usage.md quotes still come out of the flights it names (issue 17 item 19).

`benchmarks/docs_figures.py` flies the hand flight, the ramp example and the identification again (lockstep:
the same to the digit) and exits 1 naming each figure the page no longer holds.
"""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]

pytestmark = pytest.mark.e2e


def test_every_figure_docs_usage_quotes_holds(tmp_path):
    env = dict(os.environ, PYTHONPATH=os.pathsep.join([str(ROOT / "src"), os.environ.get("PYTHONPATH", "")]))
    proc = subprocess.run([sys.executable, str(ROOT / "benchmarks" / "docs_figures.py"), "--keep", str(tmp_path)],
                          cwd=ROOT, env=env, capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-2000:]
    assert proc.stdout.rstrip().endswith("figures of docs/usage.md hold"), proc.stdout[-500:]
