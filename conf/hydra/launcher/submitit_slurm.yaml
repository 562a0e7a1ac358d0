# @package hydra.launcher
# SLURM (hydra-submitit-launcher): one job per sweep point,
#   python -m deepcad_lit -m hydra/launcher=submitit_slurm hydra.launcher.partition=gpu \
#     trainer=ddp trainer.devices=4 trainer.num_nodes=2 +experiment=ours,ours_aug,...
# One task per GPU (Lightning reads the SLURM environment): tasks_per_node and nodes follow
# trainer.devices and trainer.num_nodes (set trainer.devices to a number, not -1).
_target_: hydra_plugins.hydra_submitit_launcher.submitit_launcher.SlurmLauncher
submitit_folder: ${hydra.sweep.dir}/.submitit/%j
timeout_min: 4320
cpus_per_task: 8
gpus_per_node: ${trainer.devices}
tasks_per_node: ${trainer.devices}
mem_gb: 64
nodes: ${trainer.num_nodes}
name: ${hydra.job.name}
stderr_to_stdout: false
partition: null
qos: null
comment: null
constraint: null
exclude: null
gres: null
cpus_per_gpu: null
gpus_per_task: null
mem_per_gpu: null
mem_per_cpu: null
account: null
signal_delay_s: 120
max_num_timeout: 3      # resubmit on timeout; the run resumes from checkpoints/last.ckpt
additional_parameters: {}
array_parallelism: 256
setup: null
