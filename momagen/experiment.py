"""``python -m momagen.experiment``: the task x level x method experiment grid; the command is :mod:`momagen.evaluation.experiment`."""

from momagen.cli import run
from momagen.evaluation.experiment import main

if __name__ == "__main__":
    run(main)
