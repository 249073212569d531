"""The synthetic-episode fixture module (synthetic.py) is importable by this folder's tests."""

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
