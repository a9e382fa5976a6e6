"""benchmarks/results_table.py: the statistics behind docs/results.md, on units written to disk."""

from __future__ import annotations

import importlib.util
import json
import math
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
spec = importlib.util.spec_from_file_location("results_table", ROOT / "benchmarks" / "results_table.py")
rt = importlib.util.module_from_spec(spec)
spec.loader.exec_module(rt)


def test_permutation_p_counts_the_splits():
    # 3 vs 3 with every a above every b: only the observed split and its mirror are as extreme
    assert rt.permutation_p([0.5, 0.6, 0.7], [0.1, 0.2, 0.3]) == pytest.approx(2 / 20)
    assert rt.permutation_p([0.2, 0.4], [0.4, 0.2]) == 1.0
    # one run against three: 4 splits, the highest alone is 1 of them (and its mirror none)
    assert rt.permutation_p([0.9], [0.1, 0.2, 0.3]) == pytest.approx(1 / 4)


def test_mcnemar_and_wilson_known_values():
    assert rt.mcnemar_p(0, 0) == 1.0
    assert rt.mcnemar_p(0, 6) == pytest.approx(2 / 64)  # two-sided exact: 2 · 0.5^6
    lo, hi = rt.wilson(5, 10)
    assert lo < 0.5 < hi and math.isclose(lo + hi, 1.0, abs_tol=1e-9)


def _unit(path: Path, clean: list[int], pert: list[int]) -> Path:
    """A committed unit (episodes.jsonl) with the given successes, one task."""
    rows = [{"cell": "clean", "task": "reach-v3", "episode": i, "success": s, "steps": 10,
             "latency_ms": {"act_mean": 1.0}} for i, s in enumerate(clean)]
    rows += [{"cell": "camera-1", "task": "reach-v3", "episode": i, "success": s, "steps": 10,
              "latency_ms": {"act_mean": 1.0}} for i, s in enumerate(pert)]
    path.mkdir(parents=True)
    (path / "episodes.jsonl").write_text("".join(json.dumps(r) + "\n" for r in rows))
    return path


def test_table_pairs_run_i_with_run_i_and_tests_across_seeds(tmp_path):
    a = [_unit(tmp_path / "a0", [1, 1, 0, 0], [1, 0]), _unit(tmp_path / "a1", [1, 1, 1, 1], [1, 1])]
    b = [_unit(tmp_path / "b0", [0, 0, 0, 0], [0, 0]), _unit(tmp_path / "b1", [1, 1, 1, 0], [0, 1])]
    text = rt.table({"A": a, "B": b}, [("A", "B")])
    # run 0: A alone on 2 clean + 1 perturbed; run 1: A alone on 1 clean + 1 perturbed; B never alone
    assert "| A | B | 12 | 5 | 0 | 0.062 |" in text
    assert "| A | 2 | 50 / 100 | 50 / 100 | 75.0 |" in text
    assert "| B | 2 | 0 / 75 | 0 / 50 | 25.0 |" in text
    # 2 vs 2 runs, 6 splits: clean +37.5 points (4 splits as far apart), perturbed +50 (4 splits)
    assert "| A | B | 2 vs 2 | +37.5 | 0.67 | +50.0 | 0.67 |" in text


def test_one_run_policies_get_no_seed_table(tmp_path):
    text = rt.table({"A": [_unit(tmp_path / "a", [1], [1])], "B": [_unit(tmp_path / "b", [0], [0])]}, [("A", "B")])
    assert "Per training seed" not in text and "| A | B | 2 | 2 | 0 |" in text


def test_units_pool_by_policy_in_seed_order(tmp_path, monkeypatch):
    monkeypatch.syspath_prepend(str(ROOT / "benchmarks"))  # as for the script: its siblings import by name
    spec_u = importlib.util.spec_from_file_location("results_units", ROOT / "benchmarks" / "results_units.py")
    ru = importlib.util.module_from_spec(spec_u)
    spec_u.loader.exec_module(ru)
    for name, train in [("act-s2", {"steps": 920, "batch_size": 16, "final_loss": 0.3, "date": "d",
                                    "heldout_open_loop": {"mae": 0.13, "mae_mean_action": 0.51}}),
                        ("act", {"steps": 920, "batch_size": 16, "final_loss": 0.4, "date": "d",
                                 "heldout_open_loop": {"mae": 0.14, "mae_mean_action": 0.51}}),
                        ("fast-wam-s0", {"steps": 1070, "batch_size": 16, "wall_s": 432.0, "date": "d",
                                         "final_losses_mean_last_50": {"loss": 1.5, "loss/video": 1.44, "loss/action": 0.083}}),
                        ("old-budget/act", {"steps": 380, "batch_size": 16})]:
        _unit(tmp_path / name, [1, 0], [1, 0, 0, 0])
        (tmp_path / name / "train.json").write_text(json.dumps(train))
    (tmp_path / "mt-wam-s1").mkdir()  # no episodes.jsonl: not a unit yet
    groups = ru.units(tmp_path)
    assert groups == {"fast-wam": ["fast-wam-s0"], "act": ["act", "act-s2"]}
    assert ru.row(tmp_path, "fast-wam-s0") == ("| `fast-wam-s0` | d | 1070 × 16 (432 s) | video 1.44, action 0.083 | "
                                               "50 % (1/2) clean, 25 % (1/4) perturbed |")
    assert "MAE 0.130 (mean action 0.510)" in ru.row(tmp_path, "act-s2")
    args = ru.table_args(tmp_path, groups)
    assert args[:2] == [f"fast-wam={tmp_path}/fast-wam-s0", f"act={tmp_path}/act,{tmp_path}/act-s2"]
    assert args[2:] == ["--by-axis", "fast-wam,act"]
