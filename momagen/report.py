"""``python -m momagen.report``: the paper's tables and figures from a grid; the command is :mod:`momagen.evaluation.report`."""

from momagen.cli import run
from momagen.evaluation.report import main

if __name__ == "__main__":
    run(main)
