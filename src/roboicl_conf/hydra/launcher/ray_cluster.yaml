# Hydra's Ray launcher, set up to send multirun jobs to a running Ray cluster
# (`hydra/launcher=ray_cluster`; install the extra: pip install -e ".[ray]").
#   - hydra-ray-launcher 1.2.x passes object_store_memory to ray.init, which Ray refuses when it
#     joins an existing cluster ("object_store_memory must not be provided"); null here leaves it out.
#   - Jobs run in the cluster's workers, whose working directory and environment are the cluster's:
#     the variables below are sent with the jobs as they are set here, ROBOICL_LAUNCH_DIR (the
#     directory the sweep was launched from, which the sweep directory is under) among them.
defaults:
  - ray

ray:
  init:
    address: auto               # the cluster `ray start --head` started here; or HOST:PORT
    object_store_memory: null
    runtime_env:
      env_vars:
        ROBOICL_LAUNCH_DIR: ${oc.env:ROBOICL_LAUNCH_DIR,.}
        MUJOCO_GL: ${oc.env:MUJOCO_GL,egl}
        LITELLM_LOCAL_MODEL_COST_MAP: ${oc.env:LITELLM_LOCAL_MODEL_COST_MAP,"True"}
  remote:
    num_cpus: 1
