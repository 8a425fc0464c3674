"""Issue 10's hostile-input corpus (tests/hostile/): every case ends as it is documented to.

"refused": exit code 2 and one line on stderr, no traceback; "handled": exit 0. A case's own check
looks for lost or leaked data. Cases marked ``isolate`` (hangs, unbounded memory) run in their own
process under the case's time and memory limits.
"""

from __future__ import annotations

import os
import resource
import subprocess
import sys
from pathlib import Path

import pytest
from hostile import all_cases, run_one

CASES = all_cases()
TESTS = Path(__file__).parent


def _limit(mb: int):
    def pre():
        resource.setrlimit(resource.RLIMIT_AS, (mb * 2**20, mb * 2**20))

    return pre


@pytest.mark.parametrize("c", CASES, ids=[c.name for c in CASES])
def test_hostile_case(c, tmp_path):
    if not c.isolate:
        problem = run_one(c.name, tmp_path)
        assert problem is None, f"{c.name} (class {c.klass}): {problem}"
        return
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(TESTS), str(TESTS.parent)]), "OMP_NUM_THREADS": "1"}
    try:
        p = subprocess.run(
            [sys.executable, "-m", "hostile", c.name, str(tmp_path)], env=env, capture_output=True, text=True,
            timeout=c.limit_s, preexec_fn=_limit(c.limit_mb),
        )
    except subprocess.TimeoutExpired:
        pytest.fail(f"{c.name}: hang, no result within {c.limit_s:g} s")
    assert p.returncode == 0, f"{c.name}: {p.stdout.strip()} {p.stderr[-2000:]}"


def test_corpus_covers_every_class():
    counts = {k: sum(c.klass == k for c in CASES) for k in range(1, 9)}
    assert all(n >= 3 for n in counts.values()), counts
