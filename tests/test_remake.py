"""make results: the headline list, and a moved number failing loudly."""

import json
import shutil
from pathlib import Path

import pytest

from quadteam import remake
from train import results as results_cli

ROOT = Path(__file__).resolve().parent.parent
RUN = ROOT / "results" / "recipe-S0"


def test_the_headline_list_names_committed_policies():
    headlines = remake.load_headlines()
    assert {h.row for h in headlines} >= {"0", "1", "2", "3", "5"}
    page = (ROOT / "RESULTS.md").read_text()
    for h in headlines:
        assert all((ROOT / run / "policy.npz").is_file() for run in h.runs), h.runs
        if h.figure:  # the figures it redraws: RESULTS.md shows one of them
            name = h.grid.get("name", "sweep")
            assert any(f"{run}/sweep/{name}.png" in page for run in h.runs), (h.row, name)
        if h.curves:
            assert f"{h.runs[0]}/learning_curves.png" in page, h.row


def test_a_bad_headline_list_is_one_line(tmp_path):
    bad = tmp_path / "h.toml"
    bad.write_text('[[headline]]\nrow = "9"\nruns = ["results/recipe-S0"]\nmasess = [8]\n')
    with pytest.raises(SystemExit, match=r"error: .*h.toml \[\[headline\]\] 0 \(row 9\): unknown "
                       r"key 'masess'"):  # fmt: skip
        results_cli.main(["--headlines", str(bad), "--out", str(tmp_path / "o")])
    bad.write_text('[[headline]]\nrow = "9"\nruns = ["results/recipe-S0"]\nmasses = [-8]\n')
    with pytest.raises(ValueError, match=r"row 9\): masses=\(-8.0,\) must all be positive"):
        remake.load_headlines(bad)
    with pytest.raises(SystemExit, match=r"--rows 9: not in the list \(rows: 0, 0b, 1, 2, 3, 5"):
        results_cli.main(["--rows", "9", "--out", str(tmp_path / "o")])


def test_a_moved_number_fails_loudly_and_accept_makes_it_the_committed_one(tmp_path):
    run = tmp_path / "run"
    (run / "sweep").mkdir(parents=True)
    for f in ("config.json", "policy.npz", "metrics.jsonl.gz"):
        shutil.copyfile(RUN / f, run / f)
    headlines = tmp_path / "h.toml"
    headlines.write_text(
        f'[[headline]]\nrow = "0"\nwhat = "two starts"\nruns = ["{run}"]\n'
        'speeds = [0.75]\nepisodes = 2\nname = "t"\nfigure = true\ncurves = true\n'
    )
    out = tmp_path / "out"
    args = ["--headlines", str(headlines), "--out", str(out)]
    # Nothing committed yet: nothing checked, so it fails, and writes nothing into the run.
    with pytest.raises(SystemExit, match="1 have no committed number to compare with"):
        results_cli.main(args)
    assert sorted(p.name for p in run.rglob("*")) == sorted(
        ["config.json", "policy.npz", "metrics.jsonl.gz", "sweep"]
    )
    (record,) = results_cli.main([*args, "--accept"])  # the fresh numbers become the committed
    assert record["verdict"] == "new" and record["falls"] == 0
    summary = json.loads((run / "eval" / f"{record['tag']}.json").read_text())
    assert summary["run_dir"] == str(run) and summary["out_dir"] == f"{run}/eval"
    for f in ("sweep/t.json", "sweep/t.csv", "sweep/t.png", "learning_curves.png"):
        assert (run / f).is_file(), f
    assert (out / "remake.md").read_text().count("| 0 | run |") == 1

    # A committed summary that says both starts fell, at another speed: the
    # speed moved (two starts are too few for the falls to differ by chance).
    committed = {**summary, "falls": 2, "mean_forward_speed": summary["mean_forward_speed"] - 0.1}
    (run / "eval" / f"{record['tag']}.json").write_text(json.dumps(committed))
    (run / "sweep" / "t.png").write_bytes(b"old figure")
    with pytest.raises(SystemExit) as e:
        results_cli.main(args)
    assert "1 numbers moved beyond their intervals" in str(e.value)
    assert "mean_forward_speed" in str(e.value) and "falls" not in str(e.value).split("\n", 1)[1]
    assert (run / "sweep" / "t.png").read_bytes() == b"old figure"  # left alone

    # As committed again: it passes, and the figures are redrawn in the run.
    (run / "eval" / f"{record['tag']}.json").write_text(json.dumps(summary))
    (record,) = results_cli.main(args)
    assert record["verdict"] == "same"
    assert (run / "sweep" / "t.png").read_bytes()[:4] == b"\x89PNG"


def test_make_results_writes_its_evaluations_beside_the_committed_ones(tmp_path):
    with pytest.raises(SystemExit, match="lies inside results/"):
        results_cli.main(["--rows", "2", "--out", str(ROOT / "results" / "scratch")])


def test_what_counts_as_moved():
    old = {"falls": 1, "episodes": 64, "mean_forward_speed": 0.50, "mean_yaw_rate": -0.19}
    fresh = {**old, "yaw_rate": -0.2}
    assert remake.compare(fresh, old) == ("same", [])
    # Fisher's exact test at 5 %: 0 or 7 against 1 of 64 is chance (p 1.0, 0.062),
    # 8 is not (p 0.033).
    assert remake.compare({**fresh, "falls": 0}, old)[0] == "same"
    assert remake.compare({**fresh, "falls": 7}, old)[0] == "same"
    verdict, why = remake.compare({**fresh, "falls": 8}, old)
    assert verdict == "moved" and "falls 8/64 against the committed 1/64 (Fisher" in why[0]
    assert (
        remake.compare({**fresh, "falls": 1, "episodes": 16}, {**old, "falls": 0, "episodes": 64})[
            0
        ]
        == "same"
    )
    assert remake.compare({**fresh, "mean_forward_speed": 0.519}, old)[0] == "same"
    assert remake.compare({**fresh, "mean_forward_speed": 0.53}, old)[0] == "moved"
    assert remake.compare({**fresh, "mean_yaw_rate": -0.15}, old)[0] == "moved"
    assert remake.compare({**fresh, "mean_yaw_rate": -0.15, "yaw_rate": 0.0}, old)[0] == "same"
    assert remake.compare({**fresh, "mean_forward_speed": None}, old)[0] == "moved"
    assert remake.compare(fresh, None)[0] == "new"
