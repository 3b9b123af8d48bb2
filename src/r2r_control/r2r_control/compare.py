"""Run the paper comparison (SMC-sat, HGDOB, fuzzy) and print/write its metrics.

Usage::

    python -m r2r_control.compare                       # in-process, paper scenario
    python -m r2r_control.compare --params-file my.yaml --output bags/my_study
    python -m r2r_control.compare --write-template config/template.yaml

Each run's time series (``timeseries.npz``) and metrics (``summary.json``) go into
``<output>/<run>/``; the comparison table goes to ``<output>/comparison.md`` and
``<output>/comparison.json``.
"""

from __future__ import annotations

import argparse
import datetime as _dt
import json
import os
import sys
import time
from typing import Dict, List, Optional, Sequence

from .core import parameters as P
from .core.simulation import simulate

#: The three runs of Section 5 (name -> parameter overrides).
PAPER_RUNS: Dict[str, Dict[str, str]] = {
    "smc_sat": {"observer.type": "none", "controller.switching": "saturation"},
    "hgdob": {"observer.type": "hgdob", "controller.switching": "saturation"},
    "fuzzy": {"observer.type": "fuzzy", "controller.switching": "saturation"},
}
#: Extra runs for the chattering comparison (sgn of eq. 33).
SIGN_RUNS: Dict[str, Dict[str, str]] = {
    "smc_sign": {"observer.type": "none", "controller.switching": "sign"},
    "hgdob_sign": {"observer.type": "hgdob", "controller.switching": "sign"},
}

COLUMNS = (("tension_rms", "T RMS [N]"), ("tension_peak", "T peak [N]"),
           ("line_speed_rms", "v RMS [m/s]"), ("d_T_err_rms", "d_T err [N/s]"),
           ("d_u_err_rms", "d_u err [rad/s^2]"), ("d_r_err_rms", "d_r err [rad/s^2]"),
           ("torque_u_tv", "TV M_u [N m/s]"), ("torque_r_tv", "TV M_r [N m/s]"))


def comparison_table(summaries: Dict[str, dict], baseline: str = "smc_sat") -> str:
    """Markdown table of the runs' metrics with tension/speed ratios to ``baseline``."""
    head = ["run"] + [c[1] for c in COLUMNS] + ["T / baseline", "v / baseline"]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    base = summaries.get(baseline)
    for name, s in summaries.items():
        row = [name] + [f"{s[key]:.3g}" for key, _ in COLUMNS]
        if base:
            row += [f"{s['tension_rms'] / base['tension_rms']:.3g}",
                    f"{s['line_speed_rms'] / base['line_speed_rms']:.3g}"]
        else:
            row += ["", ""]
        lines.append("| " + " | ".join(row) + " |")
    return "\n".join(lines) + "\n"


def run_comparison(params: dict, runs: Dict[str, Dict[str, str]], output: Optional[str],
                   log=print) -> Dict[str, dict]:
    """Simulate every run in process; write results under ``output`` if given."""
    summaries: Dict[str, dict] = {}
    for name, overrides in runs.items():
        t0 = time.perf_counter()
        result = simulate({**params, **overrides})
        wall = time.perf_counter() - t0
        summaries[name] = result.summary
        if output:
            result.save(os.path.join(output, name))
        log(f"  {name:11s} {wall:5.2f} s wall  tension RMS {result.summary['tension_rms']:.3e} N"
            f"  line speed RMS {result.summary['line_speed_rms']:.3e} m/s"
            + (f"  ENDED: {result.end_reason}" if result.end_reason else ""))
    return summaries


def main(argv: Optional[Sequence[str]] = None) -> int:
    parser = argparse.ArgumentParser(prog="compare", description=__doc__.split("\n")[0])
    parser.add_argument("--params-file", action="append", default=[],
                        help="ROS 2 parameter YAML file (repeatable; later files override). "
                             "Default: config/paper_scenario.yaml values (the built-in defaults).")
    parser.add_argument("--output", default=None,
                        help="folder for the results (default: bags/comparison_<UTC time>)")
    parser.add_argument("--with-sign", action="store_true",
                        help="also run SMC and HGDOB with sgn (chattering comparison)")
    parser.add_argument("--duration", type=float, default=None, help="override loop.duration, s")
    parser.add_argument("--write-template", metavar="FILE", default=None,
                        help="write the commented parameter template and exit")
    args = parser.parse_args(argv)

    if args.write_template:
        with open(args.write_template, "w", encoding="utf-8") as fh:
            fh.write(P.template_yaml())
        print(f"wrote {args.write_template}")
        return 0
    try:
        params = (P.load_parameter_files(args.params_file) if args.params_file
                  else P.validate(P.defaults()))
        if args.duration is not None:
            params = P.validate({**params, "loop.duration": args.duration})
    except P.ParameterError as exc:
        print(f"compare: {exc}", file=sys.stderr)
        return 2
    output = args.output or os.path.join(
        "bags", "comparison_" + _dt.datetime.now(_dt.timezone.utc).strftime("%Y%m%dT%H%M%SZ"))
    if os.path.exists(os.path.join(output, "comparison.json")):
        print(f"compare: {output} already holds a comparison; choose another --output",
              file=sys.stderr)
        return 2
    runs = dict(PAPER_RUNS)
    if args.with_sign:
        runs.update(SIGN_RUNS)
    print(f"in-process comparison: {params['loop.duration']:g} s at {params['loop.rate_hz']:g} Hz,"
          f" {len(runs)} runs -> {output}")
    summaries = run_comparison(params, runs, output)
    table = comparison_table(summaries)
    os.makedirs(output, exist_ok=True)
    with open(os.path.join(output, "comparison.md"), "w", encoding="utf-8") as fh:
        fh.write(table)
    with open(os.path.join(output, "comparison.json"), "w", encoding="utf-8") as fh:
        json.dump(summaries, fh, indent=2, sort_keys=True)
    print()
    print(table)
    return 0


if __name__ == "__main__":
    sys.exit(main())
