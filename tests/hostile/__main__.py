"""``python -m hostile CASE TMPDIR`` (with tests/ on sys.path): run one case; exit 0 if it holds, 1 if not."""

import sys
from pathlib import Path

from hostile import run_one

problem = run_one(sys.argv[1], Path(sys.argv[2]))
print(problem or "ok")
sys.exit(1 if problem else 0)
