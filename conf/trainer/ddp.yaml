# Multi-GPU, multi-node DistributedDataParallel: devices GPUs on each of num_nodes nodes
# (e.g. trainer.devices=4 trainer.num_nodes=2; under SLURM with hydra/launcher=submitit_slurm,
# whose tasks_per_node and nodes follow these two; under torchrun, trainer.devices is
# --nproc_per_node). The batch size is per process.
defaults:
  - default

strategy:                   # Lightning's DDP ("ddp"), its mean of a count over processes exact
  _target_: deepcad_lit.lit.strategies.DDPStrategy
accelerator: gpu
devices: -1                 # every visible GPU
num_nodes: 1
sync_batchnorm: false       # the network has LayerNorm only
use_distributed_sampler: true   # training; validation and test shares: the datamodule's own
