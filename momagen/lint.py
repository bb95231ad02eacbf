"""``python -m momagen.lint``: check a task's files; the command is :mod:`momagen.authoring.lint`."""

from momagen.authoring.lint import main
from momagen.cli import run

if __name__ == "__main__":
    run(main)
