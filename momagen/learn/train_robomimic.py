"""``python -m momagen.learn.train_robomimic --config CFG.json [--dataset D.hdf5] [--name NAME]``

robomimic's own training loop (``robomimic.scripts.train.train``) on a momagen dataset, with its
evaluation rollouts run in :class:`momagen.learn.robomimic_env.MomagenEnv`. The config is read as
robomimic's ``scripts/train.py`` reads it (``config_factory(algo_name)`` updated with the JSON; unknown
keys are errors); :func:`momagen.learn.robomimic_env.register` is the only addition, so that
robomimic's env utilities build our env for ``env_args["type"] == "momagen"``. Unlike robomimic's
script, an error in training is raised (exit code non-zero), not printed and swallowed.
Needs the ``learn`` extra (``pip install -e ".[learn]"``).
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import Any

from momagen.cli import run
from momagen.errors import MomagenError


def load_config(path: Path, dataset: Path | None = None, name: str | None = None) -> Any:
    """A locked robomimic config from a JSON file, with robomimic's ``--dataset`` / ``--name`` overrides."""
    from robomimic.config import config_factory

    if not path.is_file():
        raise MomagenError(f"config file {path} does not exist")
    ext_cfg = json.loads(path.read_text())
    if "algo_name" not in ext_cfg:
        raise MomagenError(f"{path}: a robomimic config needs 'algo_name' (e.g. \"bc\")")
    config = config_factory(ext_cfg["algo_name"])
    with config.values_unlocked():
        config.update(ext_cfg)
    if dataset is not None:
        config.train.data = str(dataset)
    if name is not None:
        config.experiment.name = name
    if not Path(config.train.data).expanduser().is_file():
        raise MomagenError(f"dataset {config.train.data} does not exist")
    config.lock()
    return config


def train(config: Any) -> None:
    """Register :class:`MomagenEnv` with robomimic and run robomimic's ``train(config, device)``."""
    import robomimic.utils.torch_utils as TorchUtils
    from robomimic.scripts.train import train as robomimic_train

    from momagen.learn.robomimic_env import register

    register()
    robomimic_train(config, device=TorchUtils.get_torch_device(try_to_use_cuda=config.train.cuda))


def main() -> int:
    parser = argparse.ArgumentParser(prog="python -m momagen.learn.train_robomimic", description=__doc__.split("\n")[0])
    parser.add_argument("--config", type=Path, required=True, help="robomimic config JSON (with algo_name)")
    parser.add_argument("--dataset", type=Path, default=None, help="override train.data")
    parser.add_argument("--name", default=None, help="override experiment.name")
    args = parser.parse_args()
    try:
        import robomimic  # noqa: F401
    except ImportError:
        raise MomagenError('robomimic is not installed; install the extra: pip install -e ".[learn]"') from None
    train(load_config(args.config, args.dataset, args.name))
    return 0


if __name__ == "__main__":
    run(main)
