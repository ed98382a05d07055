"""Evaluate checkpoints with the NYU protocol: ``python evaluate.py ckpt_path=CKPT [overrides]``.

See configs/eval.yaml for every switch and depthnet/evaluation.py for the protocol.
"""

import hydra
from hydra.core.hydra_config import HydraConfig
from omegaconf import DictConfig, open_dict

from depthnet.evaluation import evaluate


@hydra.main(version_base="1.3", config_path="configs", config_name="eval")
def main(cfg: DictConfig) -> None:
    if cfg.eval.out_dir is None:
        with open_dict(cfg):
            cfg.eval.out_dir = HydraConfig.get().runtime.output_dir
    evaluate(cfg)


if __name__ == "__main__":
    main()
