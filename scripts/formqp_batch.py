"""Run a folder of scenarios: the same as ``formqp batch ARGS``.

    python scripts/formqp_batch.py scenarios/ --out out/ --workers 2
"""

from __future__ import annotations

import sys

from formqp.cli import main

if __name__ == "__main__":
    sys.exit(main(["batch", *sys.argv[1:]]))
