# The paper's training (section 3.4): 1000 epochs, gradient clipping 1.0; batch size is the
# data's (data.batch_size, 512). Presets below override this one.
_target_: lightning.pytorch.Trainer
default_root_dir: ${paths.output_dir}
min_epochs: 1
max_epochs: 1000
accelerator: cpu
devices: 1
num_nodes: 1
precision: auto             # bf16-mixed where the CPU (AMX / AVX512-BF16) or GPU runs bf16 faster,
                            # else 32-true: deepcad_lit/lit/precision.py; or any Lightning value
gradient_clip_val: 1.0
check_val_every_n_epoch: 1
log_every_n_steps: 50
deterministic: false
