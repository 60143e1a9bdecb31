"""Figures in docs/*.md come from commands (issue 28): every generated block names the command
that printed it and the commit it ran on, and the default run's blocks say what a default run
gives now (the run is shared with tests/test_fused.py: tests/conftest.py)."""

from __future__ import annotations

import re
import shutil
import subprocess
import sys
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
    now = df.BLOCKS[key].render({"default": default_run})
    # the words are the same; each figure within CPU_SPREAD of the document's, because the
    # same seed and the same locked packages give other last bits on another CPU (numpy's and
    # OpenCV's SIMD paths), which the closed loop grows: the docs' slip error 0.41 / 0.58 pp is
    # 0.42 / 0.64 pp on an AMD EPYC without AVX-512 (22 Dec), every other figure identical
    assert _NUMBER.sub("#", body) == _NUMBER.sub("#", now), (key, body, now)
    far = [(a, b) for a, b in zip(_NUMBER.findall(body), _NUMBER.findall(now)) if not _close(a, b)]
    assert not far, (key, far)


_NUMBER = re.compile(r"[-+]?\d+(?:\.\d+)?")
CPU_SPREAD = 0.2  # relative; the measured spread above is 0.10 (0.58 -> 0.64)


def _close(doc: str, now: str) -> bool:
    """Two printed figures agree within ``CPU_SPREAD`` (relative), or within two units of the
    last printed digit (a count of 3 against 4 steps, 0.01 against 0.02)."""
    a, b = float(doc), float(now)
    unit = 10.0 ** -len(doc.partition(".")[2])
    return abs(a - b) <= max(CPU_SPREAD * max(abs(a), abs(b)), 2 * unit)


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


def test_doc_numbers_counts_hand_typed_figures_by_their_source(tmp_path: Path) -> None:
    """tools/doc_numbers.py (the audit of issue 28's item 6): a generated block's figures are not
    counted; a paragraph is sourced by a command and a commit, its own, its table's caption's or
    its section's (heading and first paragraph)."""
    import importlib.util

    spec = importlib.util.spec_from_file_location("doc_numbers", ROOT / "tools" / "doc_numbers.py")
    assert spec is not None and spec.loader is not None
    dn = importlib.util.module_from_spec(spec)
    sys.modules.setdefault("doc_numbers", dn)  # its dataclass looks its module up
    spec.loader.exec_module(dn)
    doc = tmp_path / "d.md"
    doc.write_text("# T\n\nIntro.\n\n"
                   "<!-- figures k: printed by `x` on commit 1234567 -->\n0.50 m in a block.\n<!-- figures end -->\n\n"
                   "Loose: 0.25 m and 1.5 %.\n\n"
                   "Only a command: `fitorobot-nav run` gives 3.2 s.\n\n"
                   "Caption: `fitorobot-nav bench` on commit abcdef1:\n\n| a | b |\n|---|---|\n| 0.10 ms | 0.20 ms |\n\n"
                   "## S (`fitorobot-nav run --scenario square`)\n\nTyped in with `89abcde`.\n\nThen 2.0 deg.\n")
    got = [(p.line, p.figures, p.kind) for p in dn.paragraphs(doc)]
    assert got == [(9, 2, "unsourced"), (11, 1, "command only"), (15, 2, "sourced"), (23, 1, "sourced")], got
