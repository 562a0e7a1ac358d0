"""``python -m deepcad_lit [task=NAME] [overrides...]``: one Hydra entry for every job.

The task group (``conf/task/NAME.yaml``) names the function that runs the job
(``entry: deepcad_lit.tasks.MODULE.run``); each takes the composed config.
"""

from __future__ import annotations

import hydra
from hydra.utils import get_method
from omegaconf import DictConfig


@hydra.main(version_base="1.3", config_path="../../conf", config_name="config")
def main(cfg: DictConfig):
    return get_method(cfg.entry)(cfg)


if __name__ == "__main__":
    main()
