"""benchmarks.finetune_eval pairs `shine bench` runs of the same episodes and refuses others."""

import csv
import json

import pytest

from benchmarks import finetune_eval, report

COLUMNS = ["planner", "episode", "outcome", "path_length", "time_to_goal", "avg_speed",
           "path_irregularity", "avg_angular_velocity", "avg_acceleration", "avg_jerk",
           "n_encounters", "n_left", "n_right", "n_before", "n_after", "active_collision",
           "passive_collision"]


def _run(folder, outcomes: dict[str, list[str]], seed=101):
    folder.mkdir(parents=True)
    (folder / "metrics.json").write_text(json.dumps({
        "config": {"scenario": "crossflow", "seed": seed, "episodes": 6},
        "run": {"device": "cpu", "commit": "x", "weights": None}, "timing": {}}))
    with open(folder / "episodes.csv", "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(COLUMNS)
        for planner, items in outcomes.items():
            for e in reversed(range(len(items))):  # out of order: read_run sorts by episode
                w.writerow([planner, e, items[e], 10, 12.0 + e, 1, 0, 0, 0, 1.0, 2, 1, 1, 1, 1,
                            False, False])


S, C, T = "success", "collision", "timeout"


def test_pairs_variants_by_episode_and_reports_the_fine_tune(tmp_path):
    _run(tmp_path / "eval_shipped", {"gmpcc": [S, S, C, S, T, S], "shine": [S, C, S, S, S, S]})
    _run(tmp_path / "eval_h0_rule", {"gmpcc": [S, S, S, S, S, S]})
    _run(tmp_path / "eval_finetuned", {"shine": [S, S, S, C, S, S]})
    table = finetune_eval.evaluate(tmp_path)
    v = table["variants"]
    assert v["gmpcc"]["success"]["k"] == 4 and v["h0_rule"]["success"]["k"] == 6
    assert v["gmpcc"]["collision"]["k"] == 1
    assert v["gmpcc"]["time_to_goal"]["n"] == 4
    assert v["gmpcc"]["passes_behind"]["share"] == pytest.approx(0.5)
    pair = table["paired_vs_gmpcc"]["h0_rule"]
    assert (pair["only_a"], pair["only_b"]) == (2, 0) and pair["difference"] == pytest.approx(1 / 3)
    assert set(table["paired_vs_shine"]) == {"gmpcc", "h0_rule", "shine_finetuned"}
    assert table["paired_vs_shine"]["h0_rule"]["only_a"] == 1  # episode 1: SHINE collides
    ft = table["finetuned_vs_shipped"]  # episode 1 only the fine-tune, episode 3 only shipped
    assert (ft["only_a"], ft["only_b"], ft["tie"]) == (1, 1, True)
    header, rows, device = report.render_finetune_eval(table, {"id": "ft"})
    assert device == "cpu" and all(len(r) == len(header) + 1 for r in rows)
    assert "tie" in rows[-1][-1]


def test_refuses_runs_of_other_episodes(tmp_path, capsys):
    _run(tmp_path / "eval_shipped", {"gmpcc": [S] * 6, "shine": [S] * 6})
    _run(tmp_path / "eval_finetuned", {"shine": [S] * 6}, seed=7)
    assert finetune_eval.main([str(tmp_path)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "not the same episodes" in err
    assert not (tmp_path / "finetune_eval.json").exists()
