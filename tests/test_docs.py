"""The numbers the README quotes are the committed results' (docs/results/table1.json), and the README is
short enough to read: gym.make within its first 40 lines, at most 1,500 words."""
from __future__ import annotations

import json
import re
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def _row(text: str, label: str) -> list[float]:
    line = next(line for line in text.splitlines() if line.startswith(f"| {label} |"))
    return [float(x) for x in re.findall(r"\d+\.\d+", line)]


def test_the_readmes_headline_numbers_are_the_committed_table():
    readme = (ROOT / "README.md").read_text()
    table = json.loads((ROOT / "docs/results/table1.json").read_text())
    cell = {(r["method"], r["noise"]): r for r in table["rows"]}
    ours = [x for noise in ("low", "high")
            for x in (round(cell["tandem3d", noise]["success_rate"], 3), round(cell["tandem3d", noise]["actions_mean"], 1))]
    assert _row(readme, "shipped TANDEM3D checkpoints") == ours
    paper = table["paper"]["tandem3d"]
    assert _row(readme, "paper, Table I") == [x for noise in ("low", "high")
                                              for x in (paper[noise][4], round(paper[noise][0], 1))]


def test_the_readme_starts_where_a_newcomer_starts():
    lines = (ROOT / "README.md").read_text().splitlines()
    assert any("gym.make(" in line for line in lines[:40])
    assert len(" ".join(lines).split()) <= 1500
    for page in re.findall(r"\]\((docs/[^)#]+)\)", "\n".join(lines)):
        assert (ROOT / page).exists(), page
