"""``python -m momagen.render_obs``: render a dataset's observations from its states; the command is
:mod:`momagen.obs.dataset`."""

from momagen.cli import run
from momagen.obs.dataset import main

if __name__ == "__main__":
    run(main)
