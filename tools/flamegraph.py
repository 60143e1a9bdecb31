"""A flame graph (SVG, matplotlib) from collapsed stacks: py-spy's ``--format raw`` output.

    py-spy record -r 250 --format raw -o stacks.txt -- python3 -m fitorobot_nav run --quiet
    python3 tools/flamegraph.py stacks.txt docs/performance-flamegraph.svg [--title TEXT]

py-spy writes an SVG itself (its default format); this draws one from a raw capture kept
from an earlier session (docs/performance.md: py-spy's sampler fails on this machine under a
load of 30-50, so the capture of a quiet moment is the one to draw). Frames narrower than
--min-share of all samples are left out.
"""

from __future__ import annotations

import argparse
from collections import defaultdict
from pathlib import Path


def _tree(lines: list[str]) -> tuple[dict[tuple[str, ...], int], int]:
    """Samples per stack prefix (every frame's inclusive count) and the total."""
    counts: dict[tuple[str, ...], int] = defaultdict(int)
    total = 0
    for line in lines:
        stack, _, n = line.rstrip().rpartition(" ")
        if not stack:
            continue
        # importlib's own frames (5 per nested import) left out: an import shows as its modules
        frames = tuple(f.split(" (")[0] + " (" + f.split(" (")[1].split(":")[0].split("/")[-1] + ")"
                       if " (" in f else f for f in stack.split(";") if "<frozen importlib" not in f)
        k = int(n)
        total += k
        for d in range(1, len(frames) + 1):
            counts[frames[:d]] += k
    return counts, total


def draw(stacks: Path, out: Path, title: str, min_share: float = 0.003) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    plt.rcParams["svg.fonttype"] = "none"  # text as text: a small, searchable SVG

    counts, total = _tree(stacks.read_text().splitlines())
    depth = max(len(k) for k in counts)
    fig, ax = plt.subplots(figsize=(16, 0.28 * depth + 1.2))
    # lay children out left to right inside their parent, widest first
    children: dict[tuple[str, ...], list[tuple[str, ...]]] = defaultdict(list)
    for k in counts:
        children[k[:-1]].append(k)
    x0: dict[tuple[str, ...], float] = {(): 0.0}
    todo = [()]
    cmap = plt.get_cmap("YlOrRd")
    while todo:
        parent = todo.pop()
        x = x0[parent]
        for k in sorted(children.get(parent, ()), key=lambda c: -counts[c]):
            w = counts[k] / total
            if w >= min_share:
                d = len(k) - 1
                ax.add_patch(plt.Rectangle((x, d), w, 0.95, color=cmap(0.25 + 0.5 * ((hash(k[-1]) % 97) / 97)),
                                           linewidth=0))
                if w > 0.02:
                    ax.text(x + 0.002, d + 0.45, k[-1], fontsize=6, va="center", clip_on=True)
                x0[k] = x
                todo.append(k)
            x += w
    ax.set_xlim(0, 1)
    ax.set_ylim(0, depth)
    ax.set_yticks([])
    ax.set_xlabel(f"share of the {total} samples (frames under {100 * min_share:.1f} % left out)")
    ax.set_title(title, fontsize=9)
    fig.tight_layout()
    fig.savefig(out)
    plt.close(fig)


if __name__ == "__main__":
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("stacks", type=Path)
    p.add_argument("out", type=Path)
    p.add_argument("--title", default="")
    p.add_argument("--min-share", type=float, default=0.003)
    a = p.parse_args()
    draw(a.stacks, a.out, a.title, a.min_share)
