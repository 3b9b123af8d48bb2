"""The fresh process in which the ``scale`` section times the analysis of a bag::

    python -m r2r_control.bench.analyze_child PATH

prints one JSON line: the time and peak RSS of importing the analysis and of
``load_run`` (with the metrics) of the bag at PATH.

Only ``core.metrics`` (which the benchmark's statistics use) is loaded before the
measurement starts; the analysis is imported inside :func:`analyze_bag_main`, as the
measured import.  This package's ``__init__`` loads nothing (its names are loaded on
first use), so that the start is bare."""

from __future__ import annotations

import json
import resource
import sys
import time
from typing import Optional, Sequence

from ..core.metrics import summarize


def analyze_bag_main(path: str) -> int:
    """Time and peak RSS of load_run (with the metrics) in this fresh process; prints
    one JSON line."""
    rss0 = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    t0 = time.perf_counter()
    from ..dataio.run_data import load_run  # the measured import (see the module notes)

    t1 = time.perf_counter()
    rss1 = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    run = load_run(path)
    t2 = time.perf_counter()
    summarize(run)
    t3 = time.perf_counter()
    rss2 = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    print(json.dumps({"import_s": t1 - t0, "load_run_s": t2 - t1, "summarize_s": t3 - t2,
                      "samples": int(len(run.t)), "rss_start_mb": rss0 / 1024,
                      "rss_after_import_mb": rss1 / 1024, "rss_peak_mb": rss2 / 1024,
                      "rss_analysis_mb": (rss2 - rss1) / 1024,
                      # samples the bag lacks per topic (loss in recording)
                      "missing_samples": run.summary.get("missing_samples", {})}))
    return 0


def main(argv: Optional[Sequence[str]] = None) -> int:
    args = list(sys.argv[1:] if argv is None else argv)
    if len(args) != 1:
        print("usage: python -m r2r_control.bench.analyze_child BAG", file=sys.stderr)
        return 2
    return analyze_bag_main(args[0])


if __name__ == "__main__":
    sys.exit(main())
