# Episodes on a Ray cluster (install the extra: pip install -e ".[ray]"). `concurrency` episodes are
# in flight at once, each in its own Ray actor; the driver records TRAIN, sends it and the settings
# to the actors and alone writes the run directory, so workers need no shared filesystem. Every node
# needs RoboICL installed (the same version) and, for rendering, MUJOCO_GL (forwarded from here).
name: ray
address: auto     # auto: the cluster `ray start --head` started on this machine; ray://HOST:10001 or
                  # HOST:PORT for another; null: a private Ray instance started (and stopped) by this run
num_cpus: 1       # CPUs Ray reserves per episode in flight
env: []           # environment variables sent to the workers, e.g. [OPENAI_API_KEY] for a real VLM
                  # (MUJOCO_GL, PYOPENGL_PLATFORM and LITELLM_LOCAL_MODEL_COST_MAP always are, when set)
