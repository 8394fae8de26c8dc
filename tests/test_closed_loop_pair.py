"""benchmarks.closed_loop_pair on hand-made runs: the paired counts, McNemar, the tie rule, the
renderer's rows, and one-line errors for a folder that is not a closed-loop run."""

import json

from benchmarks import closed_loop_pair, report

FIELDS = "planner,episode,outcome,time_to_goal"


def _run(folder, outcomes, rate, seed=0):
    folder.mkdir()
    rows = [FIELDS] + [f"shine,{e},{o},{10.0 + e}" for e, o in enumerate(outcomes)]
    (folder / "episodes.csv").write_text("\n".join(rows) + "\n")
    row = {"planner": "shine", "episodes": len(outcomes), "episodes_per_minute": rate,
           "ms_per_step": 60.0, "steps_run": 400, "first_call_s": 90.0, "run_s": 20.0,
           "success_rate": outcomes.count("success") / len(outcomes)}
    (folder / "closed_loop.json").write_text(json.dumps(
        {"rows": [row], "device": "cpu", "config": {"scenario": "corridor", "seed": seed}}))
    return folder


def test_pairs_episode_by_episode_and_renders(tmp_path, capsys):
    a = _run(tmp_path / "a", ["success"] * 8 + ["collision", "success"], 100.0)
    b = _run(tmp_path / "b", ["success"] * 8 + ["success", "collision"], 150.0)
    out = tmp_path / "pair.json"
    assert closed_loop_pair.main([str(a), str(b), "--labels", "matrix,scalar",
                                  "--out", str(out)]) == 0
    data = json.loads(out.read_text())
    q = data["planners"]["shine"]["paired"]
    assert (q["both"], q["only_matrix"], q["only_scalar"], q["neither"]) == (8, 1, 1, 0)
    assert q["mcnemar_p"] == 1.0 and q["difference"] == 0.0 and q["tie"]
    assert data["planners"]["shine"]["same_outcome"] == 8
    assert data["planners"]["shine"]["time_to_goal_difference_s"] == 0.0
    header, rows, _ = report.render_closed_loop_pair(data, {"id": "x"})
    assert [r[2] for r in rows] == ["matrix", "scalar"] and len(rows[0]) == len(header) + 1
    assert rows[1][-2].startswith("0.0000") and "tie" in rows[1][-2] and rows[0][-2] == "-"
    assert rows[1][-1] == "0.00" and rows[0][-1] == "-"  # time to goal, both finish alike
    assert "a tie" in capsys.readouterr().out


def test_not_a_run_is_one_line(tmp_path, capsys):
    a = _run(tmp_path / "a", ["success"], 1.0)
    assert closed_loop_pair.main([str(a), str(tmp_path / "nope"), "--out",
                                  str(tmp_path / "p.json")]) == 2
    err = capsys.readouterr().err
    assert "no closed_loop.json" in err and err.count("\n") == 1
    assert not (tmp_path / "p.json").exists()
    assert closed_loop_pair.main([str(a), str(a), "--labels", "x,x", "--out",
                                  str(tmp_path / "p.json")]) == 2
    other_seed = _run(tmp_path / "s1", ["success"], 1.0, seed=1)
    assert closed_loop_pair.main([str(a), str(other_seed), "--out",
                                  str(tmp_path / "p.json")]) == 2
    assert "ran other episodes: config seed" in capsys.readouterr().err
    longer = _run(tmp_path / "long", ["success", "success"], 1.0)
    assert closed_loop_pair.main([str(a), str(longer), "--out", str(tmp_path / "p.json")]) == 2
    assert "pair runs of the same episodes" in capsys.readouterr().err
    assert not (tmp_path / "p.json").exists()


def _bench_run(folder, outcomes, first_chunk_s, episodes_per_minute=None):
    """A `shine bench` folder: metrics.json and episodes.csv (episodes_per_minute: a run of
    several chunks)."""
    folder.mkdir()
    rows = [FIELDS] + [f"shine,{e},{o},{10.0 + e}" for e, o in enumerate(outcomes)]
    (folder / "episodes.csv").write_text("\n".join(rows) + "\n")
    (folder / "metrics.json").write_text(json.dumps({
        "planners": {"shine": {"n_episodes": len(outcomes),
                               "success_rate": outcomes.count("success") / len(outcomes)}},
        "timing": {"shine": {"first_chunk_s": first_chunk_s, "rest_s": 0.0,
                             "episodes_per_minute": episodes_per_minute,
                             "chunk": len(outcomes)}},
        "run": {"device": "cpu"}, "config": {"scenario": "corridor", "seed": 0}}))
    return folder


def test_pairs_two_shine_bench_runs(tmp_path, capsys):
    a = _bench_run(tmp_path / "a", ["success", "collision", "success"], 100.0)
    b = _bench_run(tmp_path / "b", ["success", "success", "success"], 75.0)
    out = tmp_path / "pair.json"
    assert closed_loop_pair.main([str(a), str(b), "--labels", "scalar,kernel",
                                  "--out", str(out)]) == 0
    data = json.loads(out.read_text())
    v = data["planners"]["shine"]
    kernel = v["runs"]["kernel"]
    assert kernel["first_call_s"] == 75.0 and kernel["ms_per_step"] is None
    assert (v["paired"]["only_scalar"], v["paired"]["only_kernel"]) == (0, 1)
    header, rows, _ = report.render_closed_loop_pair(data, {"id": "x"})
    assert rows[0][4] == "-" and rows[1][6] == "-" and rows[1][7] == "75.0"
    assert "first chunk 75.0 s" in capsys.readouterr().out
    chunked = _bench_run(tmp_path / "c", ["success", "success", "collision"], 50.0, 12.0)
    assert closed_loop_pair.main([str(a), str(chunked), "--out", str(out)]) == 0
    assert "12 episodes/min" in capsys.readouterr().out


def test_pairs_two_planners_of_separate_runs(tmp_path, capsys):
    """--planners shine,gmpcc: planner shine of A against gmpcc of B on the same episodes, one
    entry "shine-vs-gmpcc"; a planner a run lacks, or a malformed flag, is one line."""
    a = _bench_run(tmp_path / "a", ["success", "collision", "success"], 100.0)
    b = tmp_path / "b"
    b.mkdir()
    rows = [FIELDS] + [f"lmpcc,{e},collision,{10.0 + e}" for e in range(3)] + [
        f"gmpcc,{e},success,{11.0 + e}" for e in range(3)]
    (b / "episodes.csv").write_text("\n".join(rows) + "\n")
    (b / "metrics.json").write_text(json.dumps({
        "planners": {p: {"n_episodes": 3, "success_rate": r}
                     for p, r in (("lmpcc", 0.0), ("gmpcc", 1.0))},
        "timing": {p: {"first_chunk_s": 60.0, "rest_s": 0.0, "episodes_per_minute": None,
                       "chunk": 3} for p in ("lmpcc", "gmpcc")},
        "run": {"device": "cpu"}, "config": {"scenario": "corridor", "seed": 0}}))
    out = tmp_path / "pair.json"
    assert closed_loop_pair.main([str(a), str(b), "--planners", "shine,gmpcc", "--labels",
                                  "shine,gmpcc", "--out", str(out)]) == 0
    data = json.loads(out.read_text())
    assert list(data["planners"]) == ["shine-vs-gmpcc"]
    v = data["planners"]["shine-vs-gmpcc"]
    assert (v["paired"]["only_shine"], v["paired"]["only_gmpcc"], v["paired"]["both"]) == (0, 1, 2)
    assert v["runs"]["gmpcc"]["success_rate"] == 1.0 and v["time_to_goal_difference_s"] == 1.0
    capsys.readouterr()
    assert closed_loop_pair.main([str(a), str(b), "--planners", "shine,drl", "--out",
                                  str(tmp_path / "p.json")]) == 2
    err = capsys.readouterr().err
    assert "has no planner 'drl'" in err and err.count("\n") == 1
    assert closed_loop_pair.main([str(a), str(b), "--planners", "shine", "--out",
                                  str(tmp_path / "p.json")]) == 2
    assert not (tmp_path / "p.json").exists()
