"""The evaluation report's verdict against the best constant distance (fova_warp.evaluation)."""

from __future__ import annotations

import math

from fova_warp.evaluation import constant_verdicts, write_results
from fova_warp.metrics import METRIC_KEYS


def _summary(model_abs_rel: float, constant_abs_rel: float) -> dict:
    def metrics(abs_rel):
        return {k: (abs_rel if k == "abs_rel" else 0.5) for k in METRIC_KEYS}

    return {
        "refined": metrics(model_abs_rel),
        "coarse": metrics(model_abs_rel),
        "constant": metrics(constant_abs_rel),
        "constant_distance_m": 2.0,
        "num_images": 1,
    }


def test_a_model_behind_the_constant_gets_a_note_naming_the_set_and_both_figures():
    lines = constant_verdicts({"erp-test": _summary(0.552, 0.346), "fisheye-test": _summary(0.2, 0.397)})
    assert len(lines) == 1
    assert "erp-test" in lines[0] and "0.552" in lines[0] and "0.346" in lines[0]
    assert "train.max_minutes" in lines[0]
    assert "The model leads on no metric; the constant on AbsRel." in lines[0]  # the others equal
    assert constant_verdicts({"a": _summary(0.2, 0.3)}) == []
    assert len(constant_verdicts({"a": _summary(0.3, 0.3), "b": _summary(math.nan, 0.3)})) == 2


def test_the_note_names_the_metrics_on_which_the_model_leads():
    summary = _summary(0.5, 0.35)
    summary["refined"].update(rmse=0.3, delta3=0.83)  # ahead of the constant's 0.5 (lower, higher is better)
    summary["refined"].update(log_rmse=0.9, delta1=0.1)  # behind its 0.5
    (line,) = constant_verdicts({"s": summary})
    assert "The model leads on RMSE, delta3; the constant on AbsRel, log-RMSE, delta1." in line


def test_the_report_carries_the_note(tmp_path):
    rows = [{"name": "x", **{k: 0.5 for k in METRIC_KEYS}}]
    results = {"erp-test": {"summary": _summary(0.6, 0.3), "rows": rows, "figures": []}}
    write_results(results, tmp_path, "Run t")
    report = (tmp_path / "report.md").read_text()
    assert "> note: on erp-test" in report
    results["erp-test"]["summary"] = _summary(0.1, 0.3)
    write_results(results, tmp_path, "Run t")
    assert "note:" not in (tmp_path / "report.md").read_text()


def test_a_model_without_refinement_gets_one_row_and_a_refined_model_two():
    from fova_warp.evaluation import format_table

    plain = _summary(0.3, 0.4) | {"refinement": False}
    table = format_table({"erp-test": plain}).splitlines()
    assert [line.split(" | ")[1] for line in table[2:]] == ["model", "constant (2.00 m)"]
    refined = _summary(0.3, 0.4) | {"refinement": True}
    table = format_table({"erp-test": refined}).splitlines()
    assert [line.split(" | ")[1] for line in table[2:]] == ["refined", "coarse", "constant (2.00 m)"]
