"""``python -m momagen.merge A B ... --out C``: merge datasets; the command is :mod:`momagen.io.merge`."""

from momagen.cli import run
from momagen.io.merge import main

if __name__ == "__main__":
    run(main)
