"""Write the solver comparison report: the same as ``formqp compare ARGS``.

    python scripts/compare.py --out out/compare
    python scripts/compare.py --quick
"""

from __future__ import annotations

import sys

from formqp.cli import main

if __name__ == "__main__":
    sys.exit(main(["compare", *sys.argv[1:]]))
