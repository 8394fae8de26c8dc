"""BENCHMARKS.md is the render of results/ (benchmarks.report), and the renderers' rules on
tiny hand-made result files: ties, intervals, unknown kinds, missing files."""

import json

import pytest

from benchmarks import report

HISTORY_TEXT = "# Old page\n\n## Latency (`shine latency`)\n\nprose\n"


def test_benchmarks_md_is_the_render_of_results():
    page = report.render(report.load_manifest())
    assert report.PAGE.read_text() == page, (
        "BENCHMARKS.md is stale: run `python -m benchmarks.report` and commit it")


def test_every_result_file_is_registered():
    registered = {r["file"] for r in report.load_manifest()["result"]}
    on_disk = {p.relative_to(report.RESULTS).as_posix() for p in report.RESULTS.rglob("*.json")}
    assert on_disk == registered


def _planner(success, ci, n=50, after=0.5, after_ci=(0.4, 0.6)):
    return {"n_episodes": n, "success_rate": success, "collision_rate": 1 - success,
            "contacts": {"active": 0.0, "passive": 0.0}, "passing": {"after": after},
            "ci95": {"success_rate": list(ci), "collision_rate": [1 - ci[1], 1 - ci[0]],
                     "passing_after": list(after_ci)}}


def _metrics(scenario="corridor", perception="exact"):
    return {
        "config": {"scenario": scenario, "env": {"perception": perception}},
        "run": {"device": "cpu"},
        "planners": {"lmpcc": _planner(0.70, (0.56, 0.81)),
                     "shine": _planner(0.96, (0.87, 0.99), after=0.9, after_ci=(0.8, 0.95))},
        "paired": {"target": "shine",
                   "outcomes": {"lmpcc": {"both": 34, "only_shine": 14, "only_other": 1,
                                          "neither": 1, "mcnemar_p": 0.001}}},
    }


def _entry(tmp_path, kind, data, ident="x", topic="t"):
    (tmp_path / f"{ident}.json").write_text(json.dumps(data))
    return {"id": ident, "topic": topic, "title": f"title {ident}", "file": f"{ident}.json",
            "kind": kind, "command": f"shine thing --out {ident}", "commit": "abc1234",
            "device": "2-core CPU", "date": "2026-12-24"}


def _manifest(tmp_path, entries, unkept=()):
    lines = ['[[topic]]\nid = "t"\ntitle = "A topic"\n']
    for e in entries:
        lines.append("[[result]]\n" + "".join(f"{k} = {json.dumps(v)}\n" for k, v in e.items()))
    for u in unkept:
        lines.append("[[unkept]]\n" + "".join(f"{k} = {json.dumps(v)}\n" for k, v in u.items()))
    path = tmp_path / "index.toml"
    path.write_text("\n".join(lines))
    return path


def _history(tmp_path):
    path = tmp_path / "history.md"
    path.write_text(HISTORY_TEXT)
    return path


def test_interval_and_tie_formatting():
    assert report.with_ci(0.5, [0.25, 0.75], 2) == "0.50 [0.25, 0.75]"
    assert report.with_ci(0.5, None, 2) == "0.50"
    assert report.with_ci(None, [0.1, 0.2]) == "-"
    assert report.against(0.98, [0.87, 0.99], 2) == "0.98: tie"
    assert report.against(0.74, [0.29, 0.56], 2) == "0.74: ours lower"
    assert report.against(0.40, [0.45, 0.58], 2) == "0.40: ours higher"
    assert report.against(None, [0.1, 0.2]) == "-"
    tie = {"only_mine": 0, "only_other": 2, "mcnemar_p": 0.5}
    assert report.paired(tie).startswith("tie (0 / 2")
    assert report.paired({"only_mine": 27, "only_other": 0, "mcnemar_p": 1.5e-8}).startswith(
        "SHINE more successes")


def test_metrics_renderer_prints_a_tie_as_a_tie():
    header, rows, device = report.render_metrics(_metrics(), {"id": "c"})
    assert device == "cpu"
    by_planner = {r[3]: dict(zip(header, r[1:], strict=True)) for r in rows}
    shine, lmpcc = by_planner["shine"], by_planner["lmpcc"]
    assert shine["success [95% CI]"] == "0.96 [0.87, 0.99]"
    assert shine["reference success"] == "0.98: tie"       # the paper's 0.98 is inside
    assert shine["observations"] == "exact"
    assert lmpcc["reference success"] == "0.98: ours lower"
    assert lmpcc["paired success against SHINE"].startswith("SHINE more successes (14 / 1")
    assert shine["reference passes behind"] == "0.671: ours higher"
    # no reference outside the paper's world; tracked observations say so
    _, rows, _ = report.render_metrics(_metrics("groups", "tracked"), {"id": "g"})
    assert all(r[6] == "-" for r in rows) and rows[0][2] == "tracked (shipped)"


def test_table1_renderer_reference_and_paired_verdict():
    acc = lambda k, n: {"k": k, "n": n, "rate": k / n, "ci": [k / n - 0.05, min(k / n + 0.02, 1)]}  # noqa: E731
    block = {"selectors": {"all": {
        "accuracy": {c: acc(95, 100) for c in report.TABLE1_COSTS},
        "paired": {"J_len": {"difference": 0.0, "interval": [-0.02, 0.02], "verdict": "tie"},
                   "J_acc": {"difference": 0.1, "interval": [0.05, 0.15], "verdict": "J_theta"}},
    }}}
    data = {"candidates": "ours", "eth": block, "avg": block}
    header, rows, _ = report.render_table1(data, {"id": "t1"})
    cells = {(r[1], r[3]): dict(zip(header, r[1:], strict=True)) for r in rows}
    assert cells[("eth", "J_theta")]["reference"] == "0.984: ours lower"   # 0.984 > 0.97
    assert cells[("eth", "J_len")]["J_theta minus this cost, paired [95% CI]"].endswith("tie")
    assert cells[("eth", "J_acc")]["J_theta minus this cost, paired [95% CI]"].endswith(
        "J_theta better")
    assert cells[("pooled", "J_theta")]["reference"] == "-"  # the paper's mean is of 5 scenes


def test_worlds_branches_and_profile_renderers(tmp_path):
    worlds = {"worlds": {"groups": {"shine": {
        "n": 50, "success": 0.9, "success_ci95": [0.8, 0.96], "collision": 0.1,
        "collision_ci95": [0.04, 0.2], "active_contacts": 0.02}}},
        "paired": {"groups": None},
        "runs": {"groups": {"device": "gpu", "config": {"scenario": "groups",
                                                        "env": {"perception": "tracked"}}}}}
    _, rows, device = report.render_worlds(worlds, {"id": "w", "file": "w.json"})
    assert device == "gpu" and rows[0][0] == "w-groups-shine" and rows[0][5] == "0.90 [0.80, 0.96]"
    cell = lambda k, n, ci: {"k": k, "n": n, "rate": k / n, "ci95": ci}  # noqa: E731
    branches = {"config": {"scenario": "corridor"}, "run": {"planner": "shine"},
                "table": {"with_2_or_more_classes": cell(5, 10, [0.2, 0.8]),
                          "matter": cell(2, 5, [0.1, 0.8]),
                          "branch_collisions": {"as_run": cell(0, 5, [0.0, 0.4])},
                          "selectors": {"shine": {"all": cell(5, 5, [0.6, 1.0]),
                                                  "matter": cell(2, 2, [0.3, 1.0])},
                                        "random": {"all": cell(1, 5, [0.04, 0.5]),
                                                   "matter": cell(1, 2, [0.1, 0.9])}}}}
    _, rows, _ = report.render_branches(branches, {"id": "b"})
    verdicts = {r[0]: r[5] for r in rows}
    assert verdicts["b-random-all"] == "lower" and verdicts["b-random-matter"] == "tie"
    profile = {"repeats": 3, "device": "cpu:0", "rows": [
        {"part": "guidance", "phase": "plan", "batch": 4, "seconds": 0.002,
         "seconds_all": [0.001, 0.002, 0.003], "lower_s": 0.1, "compile_s": 0.2,
         "cost": {"flops": 4e6, "bytes_accessed": 8e3}, "hlo": {"kernels_dynamic": 12.0}}]}
    _, rows, _ = report.render_profile(profile, {"id": "p"})
    assert rows[0][4:] == ["2.00 [1.00, 3.00]", "3", "0.3", "1M", "2kB", "12"]


def test_tune_window_renderer_marks_the_recommended_window():
    from benchmarks import tune_window

    row = lambda w, norm, cos: {  # noqa: E731
        "window": w, "norm": norm, "finite": True, "episodes_finite": 4, "seconds": 1.25,
        "vs_untruncated": {"cosine": cos, "relative_error": 1 - cos, "norm_ratio": 1.0},
        "vs_smoothed": {"cosine": cos - 0.1, "relative_error": 0.5, "norm_ratio": 1.0},
        "episode_cosine_vs_untruncated_median": cos}
    windows = [row(0, 2.0, 1.0), row(50, 1.5, 0.8)]
    data = {"episodes": 4, "windows": windows, "device": "cpu",
            "smoothed": {"norm": 1.0, "samples": 8, "sigma": 0.05, "seconds": 3.0},
            **tune_window.choose(windows, 1.0)}
    assert data["recommended_window"] == 0 and data["reference"] == "untruncated"
    header, rows, device = report.render_tune_window(data, {"id": "tw"})
    assert device == "cpu" and len(rows) == 3 and len(rows[0]) == len(header) + 1
    assert rows[0][0] == "tw-0" and rows[0][1] == "0 (recommended)"
    assert rows[1][4] == "0.80 / 0.20" and rows[2][1].startswith("smoothed (8 pairs")
    exploded = tune_window.choose([row(0, 1e6, 1.0), row(50, 1.5, 0.8), row(100, 1.2, 0.9)],
                                  1.0)
    assert exploded["reference"] == "smoothed" and exploded["recommended_window"] == 100


def test_tune_renderer_rows_before_and_after_each_run():
    arm = lambda succ, t: {  # noqa: E731
        "episodes": 4, "success": {"rate": succ, "interval": [succ - 0.1, 1.0]},
        "collision": {"rate": 1 - succ, "interval": [0.0, 0.5]}, "jerk": {"mean": 0.2},
        "time_to_goal": {"mean": t}}
    data = {"estimator": "pathwise", "device": "cpu",
            "theta_before": {"pedestrian_margin": 0.1, "v_max": 1.5},
            "runs": {"adam": {"theta_after": {"pedestrian_margin": 0.11, "v_max": 1.7},
                              "cost_forward_equivalents": 20.5}},
            "held_out": {"before": arm(1.0, 17.4), "adam": arm(0.75, 15.7)},
            "paired": {"adam": {"mcnemar_p": 1.0, "success_change": {"mean": -0.25,
                                                                      "interval": [-0.5, 0.0]},
                                "time_change": {"relative": -0.096,
                                                "relative_interval": [-0.098, -0.094]}}},
            "verdict": {"adam": {"line": "NOT MET (neither target): details"}}}
    header, rows, device = report.render_tune(data, {"id": "t"})
    assert device == "cpu" and [r[0] for r in rows] == ["t-before", "t-adam"]
    assert all(len(r) == len(header) + 1 for r in rows)
    assert rows[0][2] == "0.100" and rows[1][3] == "1.70"
    assert rows[1][-1] == "NOT MET (neither target)"
    assert rows[1][11] == "-9.6 [-9.8, -9.4] %" and rows[0][9] == "-"
    # A run without the held-out loop: its objective on the eval seed, "-" for the rest.
    data = dict(data, held_out="not yet run", paired=None, verdict=None,
                objective_on_eval_seed={"before": 0.6672, "adam": 0.5418})
    header, rows, _ = report.render_tune(data, {"id": "t"})
    assert rows[1][4] == rows[1][5] == rows[1][9] == rows[1][-1] == "-"
    assert rows[1][-2] == "0.5418" and rows[0][-2] == "0.6672"


def test_tune_compare_renderer_one_row_per_theta():
    row = lambda run, label, cost, d: {  # noqa: E731
        "run": run, "label": label, "cost": cost, "theta": {"v_max": 1.5 + cost / 10,
                                                             "pedestrian_margin": 0.1},
        "objective": 0.6 + d, "difference": d, "interval": [d - 0.05, d + 0.05]}
    data = {"episodes": 64, "device": "cpu",
            "rows": [row("before", "before", 0.0, 0.0), row("adam", "adam (pathwise)", 12.8, -0.1),
                     row("cma", "CMA-ES", 12.0, -0.2)]}
    header, rows, device = report.render_tune_compare(data, {"id": "c"})
    assert device == "cpu" and [r[0] for r in rows] == ["c-0-before", "c-1-adam", "c-2-cma"]
    assert all(len(r) == len(header) + 1 for r in rows)
    assert rows[0][-1] == "-" and rows[2][2] == "12.0" and rows[2][4] == "2.70"
    assert rows[2][-1].startswith("-0.2000 [-0.2500, -0.1500]")


def test_attack_renderer_one_row_per_arm():
    arm = lambda f, n: {"failures": f, "evaluations": n, "per_1000": 1000 * f / n,  # noqa: E731
                        "per_1000_exact_interval": [0.0, 9.0],
                        "fisher_vs_iid": {"p_two_sided": 1.0}, "ratio_vs_iid": None}
    data = {"run": {"arms": ["gradient", "iid"], "objective": "brake"},
            "arms": {"gradient": arm(0, 420.9), "iid": arm(1, 423)},
            "rounds": {"rounds": 5, "stopped": "budget"}, "wall_time": {"device": "cpu"}}
    header, rows, device = report.render_attack(data, {"id": "a"})
    assert device == "cpu" and [r[0] for r in rows] == ["a-gradient", "a-iid"]
    assert all(len(r) == len(header) + 1 for r in rows)
    assert rows[0][3] == "421" and rows[1][4] == "1" and rows[0][6] == "1.000"
    assert rows[1][6] == "-" and rows[0][-1] == "5 (budget)"


def test_unknown_kind_is_rejected(tmp_path):
    entry = _entry(tmp_path, "nope", {"a": 1})
    with pytest.raises(report.ReportError, match="unknown kind 'nope'"):
        report.load_manifest(_manifest(tmp_path, [entry]))
    with pytest.raises(report.ReportError, match="unknown kind"):
        report.render_entry(entry, {"a": 1})


def test_missing_file_is_a_one_line_error(tmp_path, monkeypatch, capsys):
    entry = _entry(tmp_path, "metrics", _metrics())
    (tmp_path / "x.json").unlink()
    manifest = report.load_manifest(_manifest(tmp_path, [entry]))
    with pytest.raises(report.ReportError) as err:
        report.render(manifest, tmp_path, _history(tmp_path))
    assert "results/x.json" in str(err.value) and "no such file" in str(err.value)
    monkeypatch.setattr(report, "MANIFEST", _manifest(tmp_path, [entry]))
    monkeypatch.setattr(report, "RESULTS", tmp_path)
    assert report.main(["--stdout"]) == 2
    message = capsys.readouterr().err
    assert message.count("\n") == 1 and "no such file" in message


def test_malformed_file_and_bad_manifest_are_one_line_errors(tmp_path):
    entry = _entry(tmp_path, "metrics", {"planners": {}})
    with pytest.raises(report.ReportError, match="not a metrics file"):
        report.render(report.load_manifest(_manifest(tmp_path, [entry])), tmp_path,
                      _history(tmp_path))
    with pytest.raises(report.ReportError, match="unknown key"):
        report.load_manifest(_manifest(tmp_path, [{**entry, "comitt": "x"}]))
    with pytest.raises(report.ReportError, match="unknown topic"):
        report.load_manifest(_manifest(tmp_path, [{**entry, "topic": "zz"}]))


def test_render_is_stable_and_check_fails_on_a_stale_page(tmp_path, monkeypatch, capsys):
    entries = [_entry(tmp_path, "metrics", _metrics(), "a"),
               _entry(tmp_path, "metrics", _metrics("groups", "tracked"), "b")]
    unkept = [{"heading": "Latency (`shine latency`)", "what": "one step"}]
    manifest = report.load_manifest(_manifest(tmp_path, entries, unkept))
    page = report.render(manifest, tmp_path, _history(tmp_path))
    assert page == report.render(manifest, tmp_path, _history(tmp_path))
    assert '<a id="a-shine"></a>corridor' in page and "[2](#source-b)" in page
    assert "commit abc1234; 2-core CPU (the file records: cpu); 2026-12-24" in page
    assert f"({report.HISTORY}#latency-shine-latency)" in page
    with pytest.raises(report.ReportError, match="no heading"):
        report.render_unkept([{"heading": "Nowhere", "what": "-"}], _history(tmp_path))

    monkeypatch.setattr(report, "MANIFEST", _manifest(tmp_path, entries))
    monkeypatch.setattr(report, "RESULTS", tmp_path)
    monkeypatch.setattr(report, "PAGE", tmp_path / "BENCHMARKS.md")
    assert report.main([]) == 0
    assert report.main(["--check"]) == 0
    (tmp_path / "BENCHMARKS.md").write_text(page + "edited by hand\n")
    capsys.readouterr()
    assert report.main(["--check"]) == 1
    message = capsys.readouterr().err
    assert message.count("\n") == 1 and "stale" in message


def test_readme_figures_link_to_rows_that_hold_them():
    import re

    readme = (report.ROOT / "README.md").read_text()
    page = report.PAGE.read_text()
    rows = {m.group(1): line for line in page.splitlines()
            for m in re.finditer(r'<a id="([^"]+)"></a>', line)}
    links = re.findall(r"\[([0-9.]+)\]\(BENCHMARKS\.md#([^)]+)\)", readme)
    assert links, "README's results table links no BENCHMARKS row"
    for value, key in links:
        assert key in rows, f"README links BENCHMARKS.md#{key}, which is no row"
        assert re.search(rf"(?<![0-9.]){re.escape(value)}(?![0-9])", rows[key]), (
            f"README's {value} is not in row {key}")


def test_ci_time_parses_pytest_summaries():
    from benchmarks import ci_time

    log = ("....\n===== slowest 12 durations =====\n1.0s call x\n"
           "555 passed in 645.04s (0:10:45)\nAll checks passed!\n")
    got = ci_time.parse_pytest(log)
    assert got["passed"] == 555 and got["failed"] == 0 and got["pytest_s"] == 645.04
    log = "==== 3 failed, 550 passed, 2 skipped in 600.5s ====\n"
    got = ci_time.parse_pytest(log)
    assert (got["failed"], got["passed"], got["skipped"], got["pytest_s"]) == (3, 550, 2, 600.5)
    log = "F...\n1 failed, 594 passed in 751.58s (0:12:31)\n"  # -q: no '=' around it
    got = ci_time.parse_pytest(log)
    assert (got["failed"], got["passed"], got["pytest_s"]) == (1, 594, 751.58)
    assert ci_time.parse_pytest("no summary")["pytest_s"] is None


def test_crowd_search_renderer():
    row = lambda a, v, obj: {"strength": a, "range": 0.75, "anisotropy_lambda": 0.7,  # noqa: E731
                             "speed_mean": v, "speed_std": 0.26, "objective": obj,
                             "ks_distance": {"all": 0.05, "head-on": 0.08},
                             "ks_walking_speed": obj, "median_walking_speed": v - 0.05}
    rows = [row(5.0, 1.0, 0.09), row(6.0, 1.4, 0.4)]
    outcome = {"n": 8, "success": 0.75, "success_ci95": [0.41, 0.93], "collision": 0.25,
               "collision_ci95": [0.07, 0.59], "time_to_goal": 21.34,
               "time_to_goal_ci95": [20.0, 22.5]}
    fields = ("strength", "range", "anisotropy_lambda", "speed_mean", "speed_std")
    data = {"search": {"rows": rows, "eth_ucy_median_walking_speed": 0.9845},
            "robot_outcomes": {"points": {
                name: {"point": {k: r[k] for k in fields}, "device": "H100",
                       "planners": {"shine": outcome, "lmpcc": outcome}}
                for name, r in (("top1", rows[0]), ("preset", rows[1]))}}}
    header, out, device = report.render_crowd_search(data, {"id": "c"})
    assert device == "H100" and len(out) == 4 and len(out[0]) == len(header) + 1
    first = dict(zip(["key", *header], out[0], strict=True))
    assert first["key"] == "c-top1-shine" and first["rank"] == "1"
    assert first["objective"] == "0.090" and first["KS walking speed"] == "0.090"
    assert first["median walking speed m/s (ETH/UCY)"] == "0.95 (0.98)"
    assert first["success [95% CI]"] == "0.75 [0.41, 0.93]"
    assert first["time to goal s"] == "21.3 [20.0, 22.5]"
    assert out[2][0] == "c-preset-shine" and out[2][2] == "2"
    del data["robot_outcomes"]  # the search alone: its best points, no robot columns
    _, out, device = report.render_crowd_search(data, {"id": "c"})
    assert device is None and [r[0] for r in out] == ["c-top1", "c-top2"]
    assert out[0][-4:] == ["-"] * 4
def test_drl_seeds_renderer_rows_pick_and_spread():
    crowd = lambda s, t: {"n": 1000, "success": s, "success_ci95": [s - 0.03, s + 0.03],  # noqa
                          "collision": 0.1, "timeout": 0.9 - s, "time_to_goal": t}
    data = {"device": "NVIDIA H100 80GB HBM3", "crowds": ["reference", "calibrated"],
            "rows": {"seed1": {"training_final": {"success_rate": 0.91, "collision_rate": 0.07},
                               "crowds": {"reference": crowd(0.8, 21.5),
                                          "calibrated": crowd(0.9, None)}},
                     "shipped": {"training_final": None,
                                 "crowds": {"reference": crowd(0.786, 22.0),
                                            "calibrated": crowd(0.89, 21.0)}}},
            "spread": {"reference": {"n_seeds": 1, "min": 0.8, "max": 0.8, "overlap": True},
                       "calibrated": {"n_seeds": 0}},
            "ship": {"pick": "seed1"}}
    header, rows, device = report.render_drl_seeds(data, {"id": "drl-seeds"})
    assert device == "NVIDIA H100 80GB HBM3" and header[-1] == "ship rule"
    cells = {r[0]: dict(zip(header, r[1:], strict=True)) for r in rows}
    seed1 = cells["drl-seeds-seed1-reference"]
    assert seed1["success [95% CI]"] == "0.800 [0.770, 0.830]" and seed1["ship rule"] == "picked"
    assert seed1["training eval success / collisions"] == "0.91 / 0.07"
    assert cells["drl-seeds-seed1-calibrated"]["time to goal s"] == "-"
    assert cells["drl-seeds-shipped-reference"]["ship rule"] == "-"
    assert cells["drl-seeds-shipped-reference"]["training eval success / collisions"] == "-"
    assert "intervals overlap" in cells["drl-seeds-spread-reference"]["success [95% CI]"]
    assert "drl-seeds-spread-calibrated" not in cells  # no trained seed there


def test_drl_train_renderer_spread_over_the_second_half():
    hist = lambda *s: [{"success_rate": v, "episode": 100 * i}  # noqa: E731
                       for i, v in enumerate(s)]
    run = lambda h: {"final": {"success_rate": h[-1]["success_rate"], "collision_rate": 0.1,  # noqa: E731
                               "timeout_rate": 0.0}, "history": h, "episodes": 400,
                     "gradient_steps": 10, "env_steps": 20}
    data = {"runs": {"10": run(hist(0.0, 0.9, 0.3, 0.7, 0.5)), "2": run(hist(0.0, 0.1))},
            "wall_s": 12.0, "device": "H200"}
    header, rows, device = report.render_drl_train(data, {"id": "drl-train"})
    cells = {r[0]: dict(zip(["anchor", *header], r, strict=True)) for r in rows}
    assert [r[1] for r in rows] == ["2", "10"] and device == "H200"  # seeds in numeric order
    # the second half is episodes >= 200: 0.3, 0.7, 0.5 (the early 0.9 does not count)
    assert cells["drl-train-seed10"]["success range over the second half"] == \
        "0.30 to 0.70 (3 evaluations)"
    assert cells["drl-train-seed10"]["final eval success / collisions / timeouts"] == \
        "0.50 / 0.10 / 0.00"
    # a run whose history stops before the second half
    assert cells["drl-train-seed2"]["success range over the second half"] == "-"


def test_latency_rows_name_how_the_paths_were_timed():
    data = {"planner": "shine", "single_thread": True, "repeats": 200,
            "in_process": {"p50_ms": 2.5, "p99_ms": 3.0},
            "exported": {"p50_ms": 2.6, "p99_ms": 3.1}}
    header, rows, _ = report.render_latency(data, {"id": "lat"})
    assert [r[1] for r in rows] == ["in-process", "exported"]
    assert all(len(r) == len(header) + 1 for r in rows)
    timing = header.index("timing") + 1  # rows lead with their anchor
    assert rows[0][timing] == "one path after the other"  # files written before the interleaving
    data["timing"] = "interleaved blocks of 10 steps"
    assert report.render_latency(data, {"id": "lat"})[1][1][timing] == data["timing"]
    data["against"] = {"label": "planner.straight_wires=false", "p50_ms": 2.9, "p99_ms": 3.4}
    rows = report.render_latency(data, {"id": "lat"})[1]
    assert rows[2][1] == "in-process with planner.straight_wires=false" and rows[2][4] == "2.90"
    assert rows[1][-1] == "-"  # files written before the paired ratio
    data["exported_over_in_process"] = {"ratio": 1.012, "ci": [0.99, 1.03], "tie": True}
    assert report.render_latency(data, {"id": "lat"})[1][1][-1] == "1.012 [0.990, 1.030]: tie"


def test_stage_kernels_renderer_splits_the_kernel_row():
    data = {"device": "cpu", "rows": [
        {"batch": 64, "algebra": "scalar", "variant": None, "riccati_ms": 1.5,
         "forward_ms": 2.0, "max_rel_diff_gains": 0.0, "max_rel_diff_rollouts": 0.0},
        {"batch": 64, "algebra": "kernel", "variant": "128:noprefetch", "riccati_ms": 0.5,
         "forward_ms": 0.25, "riccati_layout_ms": 0.125, "riccati_kernel_ms": 0.375,
         "max_rel_diff_gains": 1e-7, "max_rel_diff_rollouts": 2e-7}]}
    header, rows, device = report.render_stage_kernels(data, {"id": "sk"})
    assert device == "cpu" and len(rows) == 2 and all(len(r) == len(header) + 1 for r in rows)
    assert rows[0][3] == "-" and rows[1][3] == "128:noprefetch"
    assert rows[1][4] == "0.500 (0.125 / 0.375)" and rows[1][6] == "1.0e-07 / 2.0e-07"
