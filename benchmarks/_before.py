"""
"Before" in the same run: a revision of this repository extracted and built, for a child run.

``bench_core_speed.py`` does the same inline; the covariance benchmarks share this. The child is
this same benchmark script with ``POSE_INTERP_BENCH_TREE`` set to the extracted tree (the
script puts that tree first on ``sys.path``), so before and after run the same measuring code
on the two revisions' ``pose_interp``, one after the other, under the same load.
"""

from __future__ import annotations

import contextlib
import os
from pathlib import Path
import subprocess
import sys
import tempfile

REPO = Path(__file__).resolve().parents[1]


def bench_tree() -> Path:
    """The tree whose ``pose_interp`` a benchmark measures (this one, or ``--before``'s)."""
    return Path(os.environ.get('POSE_INTERP_BENCH_TREE', REPO))


@contextlib.contextmanager
def extracted(ref: str):
    """Yield a folder holding revision ``ref`` with its C kernels built, or None (said why)."""
    with tempfile.TemporaryDirectory(prefix='bench-before-') as tmp:
        archive = subprocess.run(['git', '-C', str(REPO), 'archive', ref], capture_output=True)
        if archive.returncode != 0:
            print(f'(--before {ref}: git archive failed: {archive.stderr.decode().strip()})')
            yield None
            return
        subprocess.run(['tar', '-x', '-C', tmp], input=archive.stdout, check=True)
        built = subprocess.run([sys.executable, 'setup.py', 'build_ext', '--inplace'], cwd=tmp,
                               capture_output=True, text=True)
        if built.returncode != 0:
            print(f'(--before {ref}: build_ext failed: {built.stderr.strip()[-400:]})')
            yield None
            return
        yield tmp


def run_child(script: str, args: list[str], tree: str) -> str | None:
    """Run ``script`` with ``args`` on ``tree``'s pose_interp; its stdout, or None (said why)."""
    env = dict(os.environ, POSE_INTERP_BENCH_TREE=tree)
    run = subprocess.run([sys.executable, script, *args], env=env, capture_output=True,
                         text=True)
    if run.returncode != 0:
        print(f'(the --before child failed: {run.stderr.strip()[-600:]})')
        return None
    return run.stdout
