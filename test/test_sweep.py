"""Batch sweeps (r2r_control.sweep): grid, Monte Carlo, determinism, errors, Dask.

All runs are in-process simulations of 1 s (about 50 ms each), so the whole file
takes a few seconds plus the start of the worker processes.
"""
import csv
import importlib.util
import itertools
import json
import math
import sys

import pytest

from r2r_control import sweep as S

GRID = ["--grid", "controller.k_T2=50,200", "--grid", "controller.k_u2=50,100"]
MC = ["--monte-carlo", "6", "--vary", "plant.mismatch.inertia_scale=0.8:1.2",
      "--vary", "plant.mismatch.friction_scale=0.5:2"]


def _run(tmp_path, name, args, workers=1):
    out = tmp_path / name
    rc = S.main(args + ["--duration", "1", "--workers", str(workers),
                        "--output", str(out)])
    return rc, out


def _rows(out):
    with open(out / "results.csv", newline="") as fh:
        return list(csv.DictReader(fh))


def test_grid_2x2_rows_values_and_best(tmp_path, capsys):
    rc, out = _run(tmp_path, "grid", GRID)
    assert rc == 0
    rows = _rows(out)
    assert len(rows) == 4
    got = [(float(r["controller.k_T2"]), float(r["controller.k_u2"])) for r in rows]
    assert got == list(itertools.product([50.0, 200.0], [50.0, 100.0]))
    for r in rows:
        assert r["end_reason"] == ""
        for key in ("tension_rms", "line_speed_rms", "torque_u_tv", "torque_r_tv"):
            assert math.isfinite(float(r[key])), key
        assert float(r["duration"]) == pytest.approx(1.0)
    objective = [float(r["tension_rms"]) for r in rows]
    best = min(range(4), key=objective.__getitem__)
    doc = json.loads((out / "results.json").read_text())
    assert doc["best"] == best
    assert doc["runs"][best]["tension_rms"] == min(objective)
    md = (out / "results.md").read_text()
    assert f"run {best}:" in md and "(best)" in md
    assert "controller:" in (out / "best_params.yaml").read_text()
    assert (out / "sweep.png").stat().st_size > 1000
    assert f"best run {best}" in capsys.readouterr().out


def test_objective_option_picks_min_of_that_metric(tmp_path):
    rc, out = _run(tmp_path, "obj", GRID + ["--objective", "torque_u_tv"])
    assert rc == 0
    rows = _rows(out)
    values = [float(r["torque_u_tv"]) for r in rows]
    doc = json.loads((out / "results.json").read_text())
    assert values[doc["best"]] == min(values)


def test_results_identical_with_1_and_2_workers(tmp_path):
    rc1, out1 = _run(tmp_path, "w1", GRID, workers=1)
    rc2, out2 = _run(tmp_path, "w2", GRID, workers=2)
    assert rc1 == rc2 == 0
    assert (out1 / "results.csv").read_text() == (out2 / "results.csv").read_text()
    assert (out1 / "results.md").read_text() == (out2 / "results.md").read_text()


def test_monte_carlo_reproducible_with_seed(tmp_path):
    rc1, out1 = _run(tmp_path, "mc1", MC + ["--seed", "1"], workers=2)
    rc2, out2 = _run(tmp_path, "mc2", MC + ["--seed", "1"], workers=1)
    rc3, out3 = _run(tmp_path, "mc3", MC + ["--seed", "2"], workers=1)
    assert rc1 == rc2 == rc3 == 0
    assert (out1 / "results.csv").read_text() == (out2 / "results.csv").read_text()
    rows1, rows3 = _rows(out1), _rows(out3)
    assert len(rows1) == 6
    inertia = [float(r["plant.mismatch.inertia_scale"]) for r in rows1]
    friction = [float(r["plant.mismatch.friction_scale"]) for r in rows1]
    assert all(0.8 <= v <= 1.2 for v in inertia)
    assert all(0.5 <= v <= 2.0 for v in friction)
    assert len(set(inertia)) == 6
    assert inertia != [float(r["plant.mismatch.inertia_scale"]) for r in rows3]
    doc = json.loads((out1 / "results.json").read_text())
    assert doc["seed"] == 1 and doc["stats"]["n"] == 6


def test_grid_times_monte_carlo_names_best_mean():
    base = S.P.validate({**S.P.defaults(), "loop.duration": 1.0})
    plan = S.plan_sweep(base, S.parse_grid(["controller.k_T2=50,200"]),
                        S.parse_vary(["plant.mismatch.inertia_scale=0.9:1.1"]), 2, seed=3)
    assert plan.kind == "grid_montecarlo" and len(plan.runs) == 4
    # common random numbers: both grid points see the same two plants
    assert [r["plant.mismatch.inertia_scale"] for r in plan.runs[:2]] == \
        [r["plant.mismatch.inertia_scale"] for r in plan.runs[2:]]
    rows = [{"tension_rms": v, "end_reason": None} for v in (3.0, 1.0, 2.0, 2.0)]
    groups = S.group_by_grid(plan, rows, "tension_rms")
    assert [g["mean"] for g in groups] == [2.0, 2.0]
    assert [g["worst"] for g in groups] == [3.0, 2.0]
    assert S.best_index(rows, "tension_rms") == 1


def test_best_prefers_completed_runs():
    rows = [{"x": 1.0, "end_reason": "unwinder reached its core"},
            {"x": 2.0, "end_reason": None}, {"x": float("nan"), "end_reason": None}]
    assert S.best_index(rows, "x") == 1
    assert S.best_index(rows[:1], "x") == 0
    assert S.best_index(rows[2:], "x") is None


@pytest.mark.parametrize("args,needle", [
    (["--grid", "controller.k_T2"], "expected NAME=v1,v2"),
    (["--grid", "controller.k_T2=50,,100"], "empty value"),
    (["--grid", "controller.k_T2=50:100"], "start:stop:count"),
    (["--grid", "controller.k_T2=fast"], "expected a number"),
    (["--grid", "controller.k_T2=-5"], "must be > 0"),
    (["--grid", "controller.kT2=1,2"], "unknown parameter 'controller.kT2'"),
    (["--monte-carlo", "3", "--vary", "plant.mismatch.inertia_scale=0.8"], "lo:hi"),
    (["--monte-carlo", "3", "--vary", "plant.mismatch.inertia_scale=1.2:0.8"], "lo <= hi"),
    (["--monte-carlo", "3", "--vary", "plant.inertia=0.8:1.2"], "unknown parameter"),
    (["--monte-carlo", "3", "--vary", "observer.type=0:1"], "only numeric"),
    (["--monte-carlo", "3"], "needs at least one --vary"),
    (["--vary", "plant.mismatch.inertia_scale=0.8:1.2"], "needs --monte-carlo"),
    ([], "nothing to sweep"),
    (["--grid", "controller.k_T2=1,2", "--objective", "speed"], "--objective"),
    (["--grid", "controller.k_T2=1,2", "--set", "loop.mode=sometimes"], "loop.mode"),
    (["--grid", "controller.k_T2=1,2", "--scheduler", "yarn"], "--scheduler"),
])
def test_bad_arguments_exit_2_with_clear_message(tmp_path, capsys, args, needle):
    rc = S.main(args + ["--output", str(tmp_path / "bad"), "--workers", "1"])
    err = capsys.readouterr().err
    assert rc == 2, err
    assert "sweep: error:" in err and needle in err, err
    assert not (tmp_path / "bad" / "results.csv").exists()


def test_invalid_combination_is_refused_before_running(tmp_path, capsys):
    # eps far below a tenth of the sample period: refused by the cross-check
    rc = S.main(["--grid", "observer.hgdob.eps_tension=1e-3,1e-6", "--workers", "1",
                 "--output", str(tmp_path / "x")])
    err = capsys.readouterr().err
    assert rc == 2 and "run 1" in err and "eps_tension" in err, err


HAVE_DASK = importlib.util.find_spec("distributed") is not None


@pytest.mark.skipif(not HAVE_DASK, reason="dask.distributed is not installed "
                                          "(pip install dask distributed)")
def test_dask_local_cluster_gives_the_same_results(tmp_path):
    # 32 runs: one batch of 32 on 1 local worker, two of 16 on the 2-worker cluster
    args = GRID + ["--monte-carlo", "8", "--vary", "plant.mismatch.inertia_scale=0.8:1.2"]
    rc1, out1 = _run(tmp_path, "local", args, workers=1)
    rc2, out2 = _run(tmp_path, "dask", args + ["--scheduler", "dask-local"], workers=2)
    assert rc1 == rc2 == 0
    assert (out1 / "results.csv").read_text() == (out2 / "results.csv").read_text()
    assert json.loads((out2 / "results.json").read_text())["scheduler"] == "dask-local"


def test_missing_dask_gives_a_clear_message(tmp_path, capsys, monkeypatch):
    monkeypatch.setitem(sys.modules, "dask.distributed", None)  # import raises ImportError
    rc = S.main(GRID + ["--scheduler", "dask-local", "--output", str(tmp_path / "nodask")])
    err = capsys.readouterr().err
    assert rc == 2 and "needs Dask distributed" in err and "pip install" in err, err


# -- vectorised batches (issue 15) ----------------------------------------------------------

def test_batched_and_per_run_sweeps_give_the_same_rows(tmp_path):
    # 2 groups of 20 on 2 workers: a batch of 16 and 4 runs alone in each (BATCH_MIN)
    args = ["--monte-carlo", "20", "--vary", "plant.mismatch.inertia_scale=0.8:1.2",
            "--seed", "3", "--grid", "observer.type=hgdob,fuzzy"]
    assert [len(c) for c in S.plan_chunks([{}] * 20, workers=2)] == [16, 4]
    rc1, out1 = _run(tmp_path, "batched", args, workers=2)
    rc2, out2 = _run(tmp_path, "per_run", args + ["--per-run"], workers=2)
    assert rc1 == rc2 == 0
    batched, per_run = _rows(out1), _rows(out2)
    assert len(batched) == len(per_run) == 40
    for a, b in zip(batched, per_run):
        for metric in S.METRICS:
            x, y = float(a[metric]), float(b[metric])
            assert x == pytest.approx(y, rel=1e-12, abs=1e-300), (metric, x, y)


def test_chunks_group_runs_that_batch_together_and_feed_every_worker():
    runs = [{"observer.type": kind, "controller.k_T2": float(i)}
            for i, kind in enumerate(["hgdob", "fuzzy"] * 9)]
    chunks = S.plan_chunks(runs, workers=2, largest=4)
    assert sorted(i for c in chunks for i in c) == list(range(18))
    for chunk in chunks:
        assert len({runs[i]["observer.type"] for i in chunk}) == 1
        assert len(chunk) <= 4
    assert [len(c) for c in S.plan_chunks([{}] * 40, workers=2)] == [20, 20]
    # no batch smaller than BATCH_MIN where the runs allow (the rest goes run by run)
    assert [len(c) for c in S.plan_chunks([{}] * 20, workers=2)] == [S.BATCH_MIN, 4]


@pytest.mark.parametrize("bad, why", [
    ({"unwinder.core_inertia": -1.0}, "unwinder.core_inertia"),
    ({"web.entry_tension": 30000.0, "plant.mismatch.modulus_scale": 0.8}, "true web's E S"),
])
def test_a_chunk_with_a_bad_run_loses_only_that_run(bad, why):
    rows = S.run_chunk([{"loop.duration": 0.7}, dict({"loop.duration": 0.7}, **bad)])
    assert rows[0]["error"] is None and math.isfinite(rows[0]["tension_rms"])
    assert why in rows[1]["error"]
    assert math.isnan(rows[1]["tension_rms"])


def test_a_chunk_the_batch_cannot_run_goes_run_by_run(monkeypatch):
    import r2r_control.core.batch as batch_module

    def broken(param_sets, keep_signals=False):
        raise RuntimeError("not today")
    monkeypatch.setattr(batch_module, "simulate_batch", broken)
    runs = [{"loop.duration": 0.7, "controller.k_T2": k} for k in (80.0, 120.0)]
    rows = S.run_chunk(runs)
    for row, run in zip(rows, runs):
        assert row["error"] is None
        assert row["tension_rms"] == S.run_one(run)["tension_rms"]
