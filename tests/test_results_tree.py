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


def test_committed_figures_are_palette_pngs():
    """What quadteam.fileio.save_figure writes: a plain matplotlib PNG would be
    about three times the size in every clone."""
    from PIL import Image

    # The kept ones, of either case: the manifest's list (another test holds it
    # equal to the tree), so a scratch figure beside them is not this test's.
    listed = json.loads((ROOT / "results" / manifest.MANIFEST).read_text())["files"]
    pngs = sorted(ROOT / "results" / f for f in listed if f.lower().endswith(".png"))
    assert pngs
    for png in pngs:
        with Image.open(png) as im:
            assert im.mode == "P", f"{png.relative_to(ROOT)} is {im.mode}, not a palette PNG"


def test_save_figure_keeps_what_a_reader_sees_in_a_third_of_the_bytes(tmp_path):
    import matplotlib

    matplotlib.use("Agg", force=False)
    import matplotlib.pyplot as plt
    import numpy as np
    from PIL import Image

    from quadteam.fileio import save_figure

    fig, ax = plt.subplots(figsize=(6, 3))
    try:
        t = np.linspace(0, 4, 400)
        for k in range(5):
            ax.plot(t, np.sin(t * (k + 1)) * 0.2 + k * 0.1, label=f"{k}")
        ax.legend()
        fig.savefig(tmp_path / "plain.png", dpi=110, format="png")
        assert save_figure(fig, tmp_path / "small.png", dpi=110) == tmp_path / "small.png"
        save_figure(fig, tmp_path / "upper.PNG", dpi=110)
        fig.patch.set_alpha(0.0)  # a transparent figure is put on white
        ax.patch.set_alpha(0.0)
        save_figure(fig, tmp_path / "clear.png", dpi=110)
        save_figure(fig, tmp_path / "vector.svg", dpi=110)
    finally:
        plt.close(fig)

    def rgb(name):
        with Image.open(tmp_path / name) as im:
            assert im.mode == ("RGBA" if name == "plain.png" else "P"), name
            return np.asarray(im.convert("RGB"), float)

    plain = rgb("plain.png")
    ink = (plain < 250).any(axis=-1)  # the lines, text and axes, not the white around them
    assert 0.02 < ink.mean() < 0.5
    for name in ("small.png", "upper.PNG", "clear.png"):
        diff = np.abs(plain - rgb(name)).max(axis=-1)[ink]  # of 255, the worst channel
        assert diff.mean() < 4 and np.percentile(diff, 99) < 32, (name, diff.mean())
    assert (tmp_path / "small.png").stat().st_size < (tmp_path / "plain.png").stat().st_size / 2
    assert (tmp_path / "vector.svg").read_text().lstrip().startswith("<?xml")
