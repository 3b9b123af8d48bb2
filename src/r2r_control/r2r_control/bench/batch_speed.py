"""Section ``batch``: run-steps per second of ``core.batch.simulate_batch`` at B runs
against the scalar ``simulate()`` of the same scenario, as ratios taken in the same round
(issue 15 asks for >= 50 for HGDOB and >= 20 for fuzzy, on one core), and the traced peak
memory of a batch at two run lengths (bounded: no growth with the length)."""

from __future__ import annotations

import time
import tracemalloc
from typing import Any, Dict, List

from ..core.batch import simulate_batch
from ..core.simulation import simulate
from .core_speed import _paper_params
from .stats import log, median


def _batch_runs(observer: str, B: int, duration: float) -> List[Dict[str, Any]]:
    """B paper-scenario runs whose inertia mismatch and disturbance phase differ."""
    base = _paper_params(observer, **{"loop.duration": duration})
    return [{**base, "plant.mismatch.inertia_scale": 0.8 + 0.4 * i / max(B - 1, 1),
             "disturbance.tension.phase": 6.283 * i / max(B, 1)} for i in range(B)]


def _steps_per_s(runs: List[Dict[str, Any]]) -> float:
    t0 = time.perf_counter()
    result = simulate_batch(runs)
    dt = time.perf_counter() - t0
    return sum(s["samples"] for s in result.summaries if s is not None) / dt


def _scalar_steps_per_s(flat: Dict[str, Any]) -> float:
    t0 = time.perf_counter()
    res = simulate(flat)
    return len(res.t) / (time.perf_counter() - t0)


def _peak_memory(observer: str, B: int, duration: float) -> float:
    runs = _batch_runs(observer, B, duration)
    tracemalloc.start()
    simulate_batch(runs)
    peak = tracemalloc.get_traced_memory()[1]
    tracemalloc.stop()
    return float(peak)


def bench_batch(cfg: Dict[str, Any]) -> Dict[str, Any]:
    """Medians over ``batch_rounds`` rounds; each round times the scalar run and then
    each batch size, so the machine's load affects both alike."""
    duration, rounds, sizes = cfg["batch_duration"], cfg["batch_rounds"], cfg["batch_sizes"]
    out: Dict[str, Any] = {"run_duration_s": duration, "rounds": rounds, "observers": {}}
    for observer in ("hgdob", "fuzzy"):
        scalar: List[float] = []
        ratios: Dict[int, List[float]] = {B: [] for B in sizes}
        rates: Dict[int, List[float]] = {B: [] for B in sizes}
        flat = _paper_params(observer, **{"loop.duration": duration})
        for rnd in range(rounds):
            scalar.append(_scalar_steps_per_s(flat))
            for B in sizes:
                rates[B].append(_steps_per_s(_batch_runs(observer, B, duration)))
                ratios[B].append(rates[B][-1] / scalar[-1])
            log(f"batch {observer} round {rnd + 1}/{rounds}: scalar {scalar[-1]:.0f} "
                "steps/s; " + ", ".join(f"B = {B}: x{ratios[B][-1]:.1f}" for B in sizes))
        out["observers"][observer] = {
            "scalar_steps_per_s": median(scalar),
            "batch": {str(B): {"run_steps_per_s": median(rates[B]),
                               "ratio_to_scalar": median(ratios[B])} for B in sizes}}
    B = max(sizes)
    lengths = cfg["batch_memory_durations"]
    out["memory"] = {"B": B, "observer": "hgdob",
                     "peak_bytes": {str(d): _peak_memory("hgdob", B, d) for d in lengths}}
    return out
