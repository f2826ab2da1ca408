"""Issue 13: the rank check's TORCS side alone (6 sets of benchmarks.rank_check, seed 0) at
the checkout given, to bisect TORCS's training fitness between commits.

    git worktree add /tmp/wt-C C && cd /tmp/wt-C && \\
        PYTHONPATH=/tmp/wt-C python /work/main/docs/notes/scripts/issue13_torcs_fitness.py \\
        /tmp/wt-C 10000
"""
import sys
import tempfile
from pathlib import Path

sys.path.insert(0, sys.argv[1])
from benchmarks.rank_check import backend_fitness, draw_sets  # noqa: E402

with tempfile.TemporaryDirectory() as tmp:
    fit, wall = backend_fitness("torcs", draw_sets(6, 0), int(sys.argv[2]), 0, Path(tmp))
print("TORCS fitness", [round(x) for x in fit], "wall", round(wall))
