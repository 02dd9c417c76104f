"""The ECU step cost of this tree against an earlier commit, in interleaved fresh processes.

One process's `ecu bench` median on these shared 2-core machines sits in a fast or a slow
mode (docs/ecu.md, step cost), so a single before/after pair says little. This runs
``--pairs`` pairs, each a fresh process of the old tree (a git worktree of ``--against``
in a temporary directory) and of this one, alternating which goes first, and prints both
medians and the median of the per-pair ratios (new / old): the figures docs/ecu.md quotes
for the ninth session's speed-ups.

    .venv/bin/python bench/step_cost_pairs.py --against 1d516ac --pairs 12 [--json]

About 5 s a pair. ``--json`` prints one JSON object as the last line: ``against``,
``pairs``, ``old_median_us``, ``new_median_us``, ``ratio_median``, ``ratios``.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
from pathlib import Path

from dbc.arguments import positive_int

REPO = Path(__file__).resolve().parents[1]
_CODE = (
    "import ecu, sys; assert ecu.__file__.startswith(sys.argv[1]), ecu.__file__; "
    "from ecu.commands.bench import measure; print(measure(repeat=3)['median_us'])"
)


def _median_us(tree: Path) -> float:
    env = dict(os.environ, PYTHONPATH=str(tree))
    out = subprocess.run(
        [sys.executable, "-c", _CODE, str(tree)],
        cwd=tempfile.gettempdir(),  # not the repo: '' on sys.path would import this tree
        env=env,
        capture_output=True,
        text=True,
        check=True,
    ).stdout
    return float(out.strip().splitlines()[-1])


def pairs(against: str, n: int) -> dict[str, object]:
    with tempfile.TemporaryDirectory() as tmp:
        old = Path(tmp) / "old"
        subprocess.run(
            ["git", "-C", str(REPO), "worktree", "add", "--detach", str(old), against],
            check=True,
            capture_output=True,
        )
        try:
            olds, news, ratios = [], [], []
            for i in range(n):
                order = (old, REPO) if i % 2 == 0 else (REPO, old)
                got = {tree: _median_us(tree) for tree in order}
                olds.append(got[old])
                news.append(got[REPO])
                ratios.append(got[REPO] / got[old])
        finally:
            subprocess.run(
                ["git", "-C", str(REPO), "worktree", "remove", "--force", str(old)],
                check=False,
                capture_output=True,
            )
    return {
        "against": against,
        "pairs": n,
        "old_median_us": statistics.median(olds),
        "new_median_us": statistics.median(news),
        "ratio_median": round(statistics.median(ratios), 3),
        "ratios": [round(r, 3) for r in ratios],
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--against", required=True, help="the earlier commit")
    ap.add_argument("--pairs", type=positive_int, default=10)
    ap.add_argument("--json", action="store_true", help="one JSON object as the last line")
    args = ap.parse_args()
    known = subprocess.run(
        ["git", "-C", str(REPO), "rev-parse", "--verify", "--quiet", f"{args.against}^{{commit}}"],
        capture_output=True,
        check=False,
    )
    if known.returncode != 0:  # git worktree add would fail with a CalledProcessError
        ap.error(f"--against {args.against!r}: no such commit in {REPO}")
    out = pairs(args.against, args.pairs)
    print(
        f"ecu step cost, {out['pairs']} interleaved fresh-process pairs against "
        f"{out['against']}: medians {out['old_median_us']:.1f} -> {out['new_median_us']:.1f} "
        f"us, ratio median {out['ratio_median']:.3f} (per pair {out['ratios']})"
    )
    if args.json:
        print(json.dumps(out))


if __name__ == "__main__":
    main()
