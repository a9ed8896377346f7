"""The hostile probes (issue 25): each against a real `iec-motion serve`, each bounded in
time. tests/ holds the shared harness."""

from __future__ import annotations

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
