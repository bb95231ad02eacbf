"""``python -m momagen.explain``: why each attempt of a run failed; the command is :mod:`momagen.evaluation.explain`."""

from momagen.cli import run
from momagen.evaluation.explain import main

if __name__ == "__main__":
    run(main)
