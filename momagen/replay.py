"""``python -m momagen.replay``: replay one demo open loop; the command is :mod:`momagen.io.replay`."""

from momagen.cli import run
from momagen.io.replay import main

if __name__ == "__main__":
    run(main)
