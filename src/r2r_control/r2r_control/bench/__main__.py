"""``python -m r2r_control.bench``: the benchmark's command line (:func:`cli.main`)."""
import sys

from .cli import main

if __name__ == "__main__":
    sys.exit(main())
