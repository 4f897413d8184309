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
    with pytest.raises(SystemExit, match=r"--rows 7: not in the list \(rows: 0, 1, 2, 3, 5"):
        results_cli.main(["--rows", "7", "--out", str(tmp_path / "o")])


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
    (record,) = results_cli.main(args)  # nothing committed yet: "new", no failure
    assert record["verdict"] == "new" and record["falls"] == 0
    assert (run / "sweep" / "t.png").is_file() and (run / "learning_curves.png").is_file()
    assert (out / "remake.md").read_text().count("| 0 | run |") == 1

    # A committed summary that says both starts fell: the fresh 0 / 2 lies
    # outside its interval (16-100 %), and the speed moved.
    fresh = json.loads((out / "run" / "eval" / f"{record['tag']}.json").read_text())
    (run / "eval").mkdir()
    committed = {**fresh, "falls": 2, "mean_forward_speed": fresh["mean_forward_speed"] - 0.1}
    (run / "eval" / f"{record['tag']}.json").write_text(json.dumps(committed))
    with pytest.raises(SystemExit) as e:
        results_cli.main([*args, "--no-figures"])
    assert "1 numbers moved beyond their intervals" in str(e.value)
    assert "falls 0/2 outside the committed 2/2's interval" in str(e.value)
    assert "mean_forward_speed" in str(e.value)

    (record,) = results_cli.main([*args, "--no-figures", "--accept"])
    assert record["verdict"] == "moved"  # accepted, not failed
    assert json.loads((run / "eval" / f"{record['tag']}.json").read_text())["falls"] == 0
    assert json.loads((run / "sweep" / "t.json").read_text())[0]["falls"] == 0
    assert remake.committed(run, record["tag"])["falls"] == 0


def test_what_counts_as_moved():
    old = {"falls": 1, "episodes": 64, "mean_forward_speed": 0.50, "mean_yaw_rate": -0.19}
    fresh = {**old, "yaw_rate": -0.2}
    assert remake.compare(fresh, old) == ("same", [])
    assert remake.compare({**fresh, "falls": 4}, old)[0] == "same"  # 1/64's interval reaches 8.4 %
    verdict, why = remake.compare({**fresh, "falls": 7}, old)
    assert verdict == "moved" and "falls 7/64 outside the committed 1/64's interval" in why[0]
    assert remake.compare({**fresh, "mean_forward_speed": 0.519}, old)[0] == "same"
    assert remake.compare({**fresh, "mean_forward_speed": 0.53}, old)[0] == "moved"
    assert remake.compare({**fresh, "mean_yaw_rate": -0.15}, old)[0] == "moved"
    assert remake.compare({**fresh, "mean_yaw_rate": -0.15, "yaw_rate": 0.0}, old)[0] == "same"
    assert remake.compare({**fresh, "mean_forward_speed": None}, old)[0] == "moved"
    assert remake.compare(fresh, None)[0] == "new"
