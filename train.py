"""Train a depth network: ``python train.py experiment=quickstart`` (see docs/training.md).

The loop lives in `depthnet.training.loop`; this file only hands the composed config over.
"""

import hydra
from omegaconf import DictConfig

from depthnet.training.loop import main as train_main


@hydra.main(version_base="1.3", config_path="configs", config_name="train")
def main(cfg: DictConfig) -> None:
    train_main(cfg)


if __name__ == "__main__":
    main()
