# Where things live. root_dir is the project's checkout (the folder holding conf/).
root_dir: ${oc.env:DEEPCAD_ROOT,${hydra:runtime.cwd}}
# The shared data beside a checkout (../shared/data); absent in a user's clone.
shared_dir: ${oc.env:DEEPCAD_SHARED,${paths.root_dir}/../shared/data}
# Generated and downloaded data, caches of sampled point clouds.
data_dir: ${paths.root_dir}/data
cache_dir: ${paths.root_dir}/.cache
log_dir: ${paths.root_dir}/logs
output_dir: ${hydra:runtime.output_dir}
