"""Bags <-> run data: one format for node-stack and in-process runs (no rclpy).

* :func:`write_result_bag` writes an in-process :class:`SimulationResult` with exactly
  the topics, types and layouts the node stack records (``r2r_control.topics``).
* :func:`load_run` reads either kind of bag back into a ``SimulationResult`` (same
  column names as the in-process simulation), so metrics, plots and the lockstep
  equality check use one code path.
"""

from __future__ import annotations

import json
from typing import Any, Dict, Optional

import numpy as np

from . import bagio, topics
from .core import parameters as P
from .core.controller import INTERNAL_LABELS, ControlOutput
from .core.metrics import summarize
from .core.observers import ESTIMATE_LABELS
from .core.plant import PlantConfig
from .core.simulation import MEASUREMENT_LABELS, TRUTH_LABELS, SimulationResult


class MissingTopic(bagio.BagError):
    """The bag lacks a topic the analysis needs (the message names it)."""


def write_result_bag(result: SimulationResult, path: str, *, storage: str = "mcap") -> str:
    """Write an in-process run as a bag with the node stack's topics and layouts."""
    params = result.params
    period_ns = PlantConfig.from_flat(params).period_ns
    divider = int(params["plant.clock_divider"])
    meas, truth, est, ctrl = result.measurement, result.truth, result.estimate, result.control
    n = len(meas["t"])
    with bagio.BagWriter(path, storage=storage, run_parameters=params,
                         description="r2r_control in-process simulation") as bag:
        for topic, msgtype in topics.RECORDED_TOPICS.items():
            bag.add_topic(topic, msgtype, latched=topic in topics.LATCHED_TOPICS)
        m_cols = [meas[c] for c in MEASUREMENT_LABELS]
        t_cols = [truth[c] for c in topics.TRUTH_LABELS]
        e_cols = [est[c] for c in ESTIMATE_LABELS]
        i_cols = [ctrl[c] for c in INTERNAL_LABELS]
        mu, mr = ctrl["torque_u"], ctrl["torque_r"]
        for k in range(n):
            stamp = k * period_ns
            _t, T, wu, wr, thu, thr, Mu_a, Mr_a, v, s = (col[k] for col in m_cols)
            bag.write_joint_state(topics.MEASUREMENT, stamp, topics.MEASUREMENT_NAMES,
                                  (thu, thr, s), (wu, wr, v), (Mu_a, Mr_a, T))
            bag.write_joint_state(topics.TRUTH, stamp, topics.TRUTH_LABELS,
                                  effort=[c[k] for c in t_cols])
            if k % divider == 0:
                bag.write_clock(stamp)
            bag.write_joint_state(topics.ESTIMATE, stamp, ESTIMATE_LABELS,
                                  effort=[c[k] for c in e_cols])
            bag.write_joint_state(topics.COMMAND, stamp, topics.COMMAND_NAMES,
                                  effort=(mu[k], mr[k]))
            bag.write_joint_state(topics.INTERNALS, stamp, INTERNAL_LABELS,
                                  effort=[c[k] for c in i_cols])
        state = "ended" if result.end_reason else "finished"
        status = {"state": state, "step": n - 1, "t": float(meas["t"][-1]), "samples": n,
                  "reason": result.end_reason or "", "mode": "in-process"}
        bag.write_string(topics.STATUS, (n - 1) * period_ns, json.dumps(status))
    return path


def _align(data: bagio.TopicData, stamps: np.ndarray, field: str) -> np.ndarray:
    """Rows of ``data.<field>`` at ``stamps`` (NaN where the bag has no sample)."""
    values = getattr(data, field)
    out = np.full((stamps.size, values.shape[1]), np.nan)
    idx = np.searchsorted(data.stamp_ns, stamps)
    idx_c = np.clip(idx, 0, max(len(data) - 1, 0))
    hit = (idx < len(data)) & (data.stamp_ns[idx_c] == stamps) if len(data) else \
        np.zeros(stamps.size, bool)
    out[hit] = values[idx_c[hit]]
    return out


def load_run(path: str, *, require_truth: bool = True) -> SimulationResult:
    """Read a run's bag (node stack or in-process) into a :class:`SimulationResult`.

    Rows are the samples of ``/r2r/measurement``; the other topics are aligned on its
    stamps (NaN where a sample is missing).  ``summary`` holds the metrics of
    :func:`r2r_control.core.metrics.summarize` plus ``missing_samples`` per topic.

    Raises
    ------
    bagio.BagError
        If the bag cannot be read; :class:`MissingTopic` (a BagError) naming the topic if
        one that the analysis needs is absent.
    """
    needed = [topics.MEASUREMENT, topics.COMMAND, topics.INTERNALS, topics.ESTIMATE]
    if require_truth:
        needed.append(topics.TRUTH)
    summary = bagio.bag_summary(path)
    missing = [t for t in needed if summary["topics"].get(t, {}).get("count", 0) == 0]
    if missing:
        have = ", ".join(t for t, v in summary["topics"].items() if v.get("count")) or "none"
        raise MissingTopic(path, f"no messages on {', '.join(missing)} (the analysis needs "
                                 f"them); the bag has: {have}")
    data = bagio.read_bag(path, needed)
    m = data[topics.MEASUREMENT]
    stamps = m.stamp_ns
    meas = {"t": m.stamp.copy(), "tension": m.effort[:, 2].copy(),
            "omega_u": m.velocity[:, 0].copy(), "omega_r": m.velocity[:, 1].copy(),
            "theta_u": m.position[:, 0].copy(), "theta_r": m.position[:, 1].copy(),
            "torque_u": m.effort[:, 0].copy(), "torque_r": m.effort[:, 1].copy(),
            "line_speed": m.velocity[:, 2].copy(), "web_length": m.position[:, 2].copy()}
    assert tuple(meas) == MEASUREMENT_LABELS

    def labeled(topic: str, labels) -> Dict[str, np.ndarray]:
        d = data[topic]
        if tuple(d.names) != tuple(labels):
            raise bagio.BagError(path, f"{topic} has labels {list(d.names)}, expected "
                                       f"{list(labels)}")
        values = _align(d, stamps, "effort")
        return {name: values[:, i] for i, name in enumerate(labels)}

    est = labeled(topics.ESTIMATE, ESTIMATE_LABELS)
    internals = labeled(topics.INTERNALS, INTERNAL_LABELS)
    cmd = _align(data[topics.COMMAND], stamps, "effort")
    control = {"t": meas["t"].copy(), "torque_u": cmd[:, 0], "torque_r": cmd[:, 1],
               **internals}
    control = {k: control[k] for k in ControlOutput._fields}
    truth: Dict[str, np.ndarray] = {}
    if require_truth:
        truth = {"t": meas["t"].copy(), **labeled(topics.TRUTH, topics.TRUTH_LABELS)}
        truth = {k: truth[k] for k in TRUTH_LABELS}
    try:
        params = bagio.read_run_parameters(path)
    except bagio.BagError:
        params = {}
    end_reason = None
    try:
        statuses = bagio.read_strings(path, topics.STATUS)
        if statuses:
            last = json.loads(statuses[-1][1])
            if last.get("state") == "ended":
                end_reason = last.get("reason") or "ended"
    except (bagio.BagError, ValueError):
        pass
    result = SimulationResult(params=params, measurement=meas, truth=truth, estimate=est,
                              control=control, end_reason=end_reason)
    missing_samples = {t: int(len(stamps) - len(data[t])) for t in needed}
    if require_truth:
        result.summary = summarize(result)
    result.summary["missing_samples"] = missing_samples
    result.summary["bag"] = str(path)
    return result
