# @package hydra.launcher
# Local parallel sweeps (hydra-joblib-launcher): python -m deepcad_lit -m hydra/launcher=joblib ...
# n_jobs runs at once; each uses torch's threads, so keep n_jobs * threads <= cores.
_target_: hydra_plugins.hydra_joblib_launcher.joblib_launcher.JoblibLauncher
n_jobs: 2
backend: null
prefer: processes
require: null
verbose: 0
timeout: null
pre_dispatch: 2*n_jobs
batch_size: auto
temp_folder: null
max_nbytes: null
mmap_mode: r
