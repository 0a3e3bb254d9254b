"""``python -m train.recorded [--full] [--json PATH]``: rerun the chapters against their recorded figures.

The check and the figures it checks against live with the tests, in ``tests/recorded.py`` and
``tests/recorded_figures.json`` (``python -m tests.recorded --help`` lists the options). This
command runs that check from a source checkout, so the standing check keeps its name; an
installed package without the tests says so in one ``error:`` line and exits with 2.
"""

from __future__ import annotations

import runpy
import sys
from pathlib import Path

CHECK = Path(__file__).resolve().parents[1] / "tests" / "recorded.py"


def main() -> None:
    """Run ``tests/recorded.py`` as ``__main__`` with this command's arguments."""
    if not CHECK.is_file():
        print(f"error: the recorded-figures check lives in a source checkout's tests/recorded.py, "
              f"and {CHECK} does not exist; run this from a clone of the repository", file=sys.stderr)
        sys.exit(2)
    sys.argv[0] = str(CHECK)
    runpy.run_path(str(CHECK), run_name="__main__")


if __name__ == "__main__":
    main()
