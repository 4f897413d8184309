"""The clone stays small: results/ holds only what RESULTS.md cites, listed.

Every file under results/ is in results/MANIFEST.json with its SHA-256 and
the row it backs; no trajectory or checkpoint is kept; each run is under
3 MB and the whole under 25 MB; RESULTS.md's figures exist (a PNG under
300 kB, a GIF under 2 MB); the notebook is
kept without outputs.
"""

import json
import re
from pathlib import Path

from quadteam import manifest

ROOT = Path(__file__).resolve().parent.parent


def test_results_match_their_manifest_and_limits():
    assert manifest.problems() == []


def test_every_figure_results_md_shows_is_there_and_small():
    text = (ROOT / "RESULTS.md").read_text()
    figures = re.findall(r"!\[[^\]]*\]\(([^)]+)\)", text)
    assert figures, "RESULTS.md shows no figure"
    for fig in figures:
        path = ROOT / fig
        assert path.is_file(), fig
        limit = 2 * 2**20 if fig.endswith(".gif") else 300 * 1024  # a video, or a figure
        assert path.stat().st_size <= limit, fig
    assert len(text.splitlines()) <= 200


def test_the_notebook_is_kept_without_outputs():
    nb = json.loads((ROOT / "notebooks" / "training_results.ipynb").read_text())
    for cell in nb["cells"]:
        if cell["cell_type"] == "code":
            assert cell.get("outputs") == [] and cell.get("execution_count") is None
