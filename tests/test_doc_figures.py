"""Figures in docs/*.md come from commands (issue 28): every generated block names the command
that printed it and the commit it ran on, and the default run's blocks say what a default run
gives now (the run is shared with tests/test_fused.py: tests/conftest.py)."""

from __future__ import annotations

import re
import shutil
import subprocess
from pathlib import Path

import pytest

from fitorobot_nav.app import doc_figures as df

ROOT = Path(__file__).resolve().parents[1]
DOCS = sorted((ROOT / "docs").glob("*.md"))


def _blocks() -> list[tuple[Path, re.Match[str], str]]:
    out = []
    for path in DOCS:
        text = path.read_text(encoding="utf-8")
        for m in df.BEGIN.finditer(text):
            out.append((path, m, text[m.end():text.index(df.END, m.end())]))
    return out


def test_every_block_names_its_command_and_a_commit_of_this_history() -> None:
    blocks = _blocks()
    assert {m.group("key") for _, m, _ in blocks} == set(df.BLOCKS)  # each block once, each in its document
    for path, m, body in blocks:
        key = m.group("key")
        assert path.name == df.BLOCKS[key].doc and m.group("command") == df.show_command(key), (path, key)
        assert body.strip() and "<!-- figures" not in body, (path, key)  # filled, not nested
        commit = m.group("commit").removesuffix("+changes")
        if shutil.which("git") and (ROOT / ".git").exists():
            ok = subprocess.run(["git", "-C", str(ROOT), "cat-file", "-e", f"{commit}^{{commit}}"], capture_output=True)
            assert ok.returncode == 0, f"{path.name}: block {key} names commit {commit}, not in this history"
    text = "".join(p.read_text(encoding="utf-8") for p in DOCS)
    begins = text.count("<!-- figures ") - text.count(df.END)
    assert begins == text.count(df.END) == len(blocks)  # no marker broken or left open


def test_the_experiments_generated_part_names_its_command_and_commits() -> None:
    from fitorobot_nav.reporting import results_doc as rd

    text = (ROOT / "docs" / "results.md").read_text(encoding="utf-8")
    part = text[text.index(rd.BEGIN):text.index(rd.END)]
    assert re.search(r"Generated \d{4}-\d\d-\d\d \d\d:\d\d UTC on commit [0-9a-f]{7,40}", part)
    assert "by `python3 -m fitorobot_nav.reporting.results_doc`" in part


@pytest.mark.parametrize("key", [k for k, b in df.BLOCKS.items() if b.runs == ("default",)])
def test_the_default_runs_figures_in_the_docs_are_a_default_runs(default_run: df.Measured, key: str) -> None:
    """The block's text, rendered from a default run now, is what the document holds: a change
    that moves the default run's figures must regenerate them (python3 -m fitorobot_nav.app.doc_figures)."""
    body = next(b for p, m, b in _blocks() if m.group("key") == key)
    assert body == df.BLOCKS[key].render({"default": default_run}), key


def test_the_certificate_sentence_counts_what_the_summary_counts(default_run: df.Measured) -> None:
    c = default_run.summary["certificate"]
    outside = [s for s in default_run.steps if s.outside_w]
    assert len(outside) == c["mismatch_outside_W_steps"]
    assert sum(s.clipped for s in default_run.steps) == c["params_clipped_steps"]
    assert all(s.t <= default_run.summary["sim_time_s"] for s in default_run.steps)


def test_splice_replaces_one_block_and_its_commit() -> None:
    doc = ("a\n<!-- figures k: printed by `x` on commit 1234567 -->\nold\n<!-- figures end -->\nb\n")
    new = df.splice(doc, "k", "new\n", "89abcde")
    assert new == f"a\n<!-- figures k: printed by `{df.show_command('k')}` on commit 89abcde -->\nnew\n{df.END}\nb\n"
    with pytest.raises(ValueError, match="appears 0 times"):
        df.splice(doc, "other", "x\n", "89abcde")
