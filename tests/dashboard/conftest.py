from __future__ import annotations

import sys
from pathlib import Path

# tests/link/link_helpers.py (the fake supervisor, wait_for) is shared with these tests.
sys.path.insert(0, str(Path(__file__).resolve().parent.parent / "link"))
