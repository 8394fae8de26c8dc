"""benchmarks.bench_logs: planner rows read back from worlds and `shine bench` logs, the unpaired
difference to the first row, one-line errors, and its renderer; the finetune.json renderer."""

import json

import pytest

from benchmarks import bench_logs, report

WORLDS_LOG = """\
python -m benchmarks.worlds: started circle_crossing: -m shine_cli bench --scenario \
circle_crossing --episodes 1024 --planners shine --seed 3 --out X --chunk 1024 --set \
env.perception=exact --set planner.prediction=observed
python -m benchmarks.worlds: circle_crossing finished rc 0 in 231.2 s
| world | planner | n | success [95% CI] | collisions | active contacts | passive | time to goal s \
| time / human's |
|---|---|---|---|---|---|---|---|---|
| circle_crossing | shine | 1024 | 0.956 [0.942, 0.967] | 0.044 | 0.015 | 0.029 | 6.44 | - |
"""

BENCH_RUN = """\
Table II: crossflow scenario (the paper's columns: its corridor) (rates absolute).

| metric | LMPCC (paper) | Guidance-MPCC (ours, n=4096) | SHINE (paper) | SHINE (ours, n=4096) |
|---|---|---|---|---|
| success rate (up) | 0.980 | {g} [0.927, 0.942] | 0.980 | 0.940 [0.932, 0.947] |
| collision rate (down) | 0.020 | 0.065 [0.058, 0.073] | 0.020 | 0.060 [0.053, 0.068] |

| method | active | passive |
|---|---|---|
| Guidance-MPCC (ours, n=4096) | 0.030 [0.025, 0.036] | 0.035 [0.029, 0.041] |
| SHINE (ours, n=4096) | 0.032 [0.027, 0.038] | 0.028 [0.024, 0.034] |
"""


def test_rows_of_a_worlds_log_and_of_two_bench_runs_in_one_log(tmp_path):
    (tmp_path / "w.log").write_text(WORLDS_LOG)
    (tmp_path / "b.log").write_text(BENCH_RUN.format(g="0.935") + BENCH_RUN.format(g="0.900"))
    data = bench_logs.summarize([("exact", str(tmp_path / "w.log")),
                                 ("first,second", str(tmp_path / "b.log"))])
    rows = data["rows"]
    assert [(r["label"], r["planner"]) for r in rows] == [
        ("exact", "shine"), ("first", "Guidance-MPCC"), ("first", "SHINE"),
        ("second", "Guidance-MPCC"), ("second", "SHINE")]
    w = rows[0]
    assert w["sets"] == ["env.perception=exact", "planner.prediction=observed"]
    assert (w["n"], w["success"], w["success_ci"], w["active"]) == (1024, 0.956, [0.942, 0.967],
                                                                     0.015)
    assert rows[1]["world"] == "crossflow" and rows[2]["passive"] == 0.028
    assert rows[3]["success"] == 0.900
    # Newcombe's unpaired interval from the printed Wilson bounds
    d = rows[1]["minus_first"]
    assert d["difference"] == pytest.approx(0.935 - 0.956)
    assert d["ci"][0] < d["difference"] < d["ci"][1] and d["ci"][1] < 0 and d["excludes_zero"]
    lo, hi = bench_logs.difference_interval(0.5, [0.4, 0.6], 0.5, [0.4, 0.6])
    assert lo == pytest.approx(-hi) == pytest.approx(-0.1 * 2 ** 0.5)
    header, out, _ = report.render_bench_logs(data, {"id": "x"})
    assert len(out) == 5 and all(len(r) == len(header) + 1 for r in out)
    assert out[0][4] == "env.perception=exact, planner.prediction=observed"


def test_bad_logs_and_labels_are_one_line_errors(tmp_path, capsys):
    (tmp_path / "empty.log").write_text("nothing here\n")
    (tmp_path / "b.log").write_text(BENCH_RUN.format(g="0.935") * 2)
    out = tmp_path / "o.json"
    for args, message in [([f"x={tmp_path}/empty.log"], "no planner row"),
                          ([f"x={tmp_path}/missing.log"], "missing.log"),
                          ([f"a,b,c={tmp_path}/b.log"], "2 runs, 3 labels"),
                          (["nolabel"], "expected LABEL=LOG")]:
        assert bench_logs.main([*args, "--out", str(out)]) == 2
        err = capsys.readouterr().err.strip()
        assert message in err and "\n" not in err and "Traceback" not in err
        assert not out.exists()
    assert bench_logs.main([f"b={tmp_path}/b.log", "--out", str(out), "--device", "D"]) == 0
    assert json.loads(out.read_text())["device"] == "D"


def test_finetune_renderer_one_row_per_round():
    data = {"finished": False, "report": {"seconds": 457.5, "rounds": [
        {"round": 1, "labelled": 344, "new": 344, "closed_loop_loss_before": 0.785,
         "closed_loop_loss_after": 0.716, "mean_step_loss": 0.82},
        {"round": 2, "labelled": 0, "loss": None}]}}
    header, rows, _ = report.render_finetune(data, {"id": "f"})
    assert [r[1:4] for r in rows] == [["1", "344 (344)", "0.7850 -> 0.7160"], ["2", "0 (0)", "-"]]
    assert rows[0][4] == "-" and rows[0][6] == "no"  # no uniform loss recorded in this run
    assert all(len(r) == len(header) + 1 for r in rows)
