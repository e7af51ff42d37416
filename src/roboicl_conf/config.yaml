# RoboICL: top-level configuration. Every group mirrors a plugin kind; every option below can be
# overridden on the command line (`python -m roboicl_core embodiment=franka shots=3`).
defaults:
  - _self_              # first, so group presets (context, experiment) override the knobs below
  - embodiment: franka
  - model: scripted     # offline privileged expert; `model=litellm model.name=...` for a real VLM
  - memory: anchored
  - gate: none
  - demos: store         # where TRAIN demonstrations come from: store | robomimic | lerobot
  - executor: local      # where episodes run: local (this machine) | ray (a Ray cluster)
  - context: null       # a (J, B) allocation preset, e.g. context=j12_b12
  - experiment: null    # a paper ablation, e.g. -m experiment=context_allocation
  - optional budget: ${model}  # a model plugin's own spending defaults (budget/<model>.yaml), if it ships one

command: run            # run | record | export  (set by `python -m roboicl_core record ...`)

task: null              # one task the embodiment registered (task=lift); null: the first one it registered

tasks: null             # several tasks in one suite: tasks=all or tasks=[lift,stack] (overrides task)
shots: 0                # K demonstrations in the TRAIN context
blocks_per_demo: auto   # J windows per demonstration; auto: 12 at K=1, 5 at K>=2
window_method: uniform  # TRAIN windows: uniform (paper rule) | terminal_fallback (last window at the latest
                        # valid start, terminal frame behind a gap; door uses it) | gripper_events (shot scaling)
memory_slots: auto      # B LIVE slots; auto: 25 at K=0, 12 at K=1, 5 at K>=2
horizon: auto           # H action rows per call; auto: from the task's step limit (paper table)
plan_rows: null         # rows predicted per call (P >= H); null: P = H. H rows run per segment and
                        # a gate (gate=jev) may run the next segment of the same plan without a call
max_reused_segments: null  # most gate-approved segments per plan; null: as many as plan_rows holds
layouts: 2              # evaluation layouts 0..layouts-1 (or an explicit list)
seed: 0
image_cap: 50           # images per request; a configuration that cannot fit is refused
max_corrections: 2      # extra model calls from one observation after a rejection
episodes: 3             # `record`: demonstrations to record
step_limit: null        # override the task's step limit T

# Spending limits; null is unlimited. Episode limits are checked before each model call (an episode
# that reaches one ends with its score as it stands, ended_by: budget); the run limit between episodes
# (the run stops after the current one; rerun the same command with a higher limit to continue).
# model=litellm sets finite defaults (the litellm plugin's budget/litellm.yaml). Never part of the resume fingerprint.
budget:
  max_calls: null                 # model calls per episode
  max_input_tokens: null          # input tokens per episode (cached included)
  max_cost_usd: null              # USD per episode (litellm's price map; unknown prices count 0)
  run_max_cost_usd: null          # USD per run directory, finished episodes included
  max_consecutive_refusals: 12    # calls in a row that move nothing (12 = four safety holds at max_corrections=2)

demo_store: ${oc.env:ROBOICL_DEMO_STORE,${oc.env:HOME}/.cache/roboicl/demos}
run_dir: ${hydra:runtime.output_dir}
video: true             # write an MP4 of the camera mosaic per episode
concurrency: 1          # episodes of the suite in flight at once, each in its own worker process
                        # (executor=ray: each in its own Ray actor)
tracking:               # log episodes and the run summary to experiment trackers (extras: roboicl[tracking], roboicl[wandb])
  mlflow: false         # true: every episode a nested MLflow run, the run's summary, config and reports
  uri: null             # null: $MLFLOW_TRACKING_URI, else sqlite:///mlflow.db in the launch directory
  experiment: roboicl    # the MLflow experiment / the W&B project
  wandb: false          # true: the run in Weights & Biases, its episodes as history steps and one table
  wandb_mode: offline   # offline (wandb sync uploads later) | online (needs WANDB_API_KEY)
  wandb_dir: null       # where W&B writes (null: $WANDB_DIR or ./wandb)
export:                 # `python -m roboicl_core export ...`: the store's demonstrations in another format
  format: lerobot       # lerobot (a LeRobot v3.0 dataset folder) | robomimic (one HDF5 file)
  out: null             # where (null: exports/<embodiment>/<task>-<format>[.hdf5])
  episodes: null        # how many stored demonstrations (null: all)
  env_type: 1           # robomimic's env_args.type (1 robosuite, 2 gym)
  overwrite: false      # replace a previous RoboICL export (never a folder or file it did not write)

hydra:
  # Run directories are named by the command's overrides, so rerunning the same command resumes
  # the same run (finished episodes are skipped). Pass hydra.run.dir=... for a fresh one.
  # (roboicl_path: turns the slashes of model names and overrides into underscores, one folder each.)
  run:
    dir: runs/${roboicl_path:${embodiment.name}-${model.name}}/${roboicl_path:${hydra.job.override_dirname}}
  sweep:
    # Under the launching shell's directory (ROBOICL_LAUNCH_DIR, set by the command line and sent to
    # Ray workers by hydra/launcher=ray_cluster), so jobs a launcher runs elsewhere write where the
    # sweep's comparison is gathered.
    dir: ${oc.env:ROBOICL_LAUNCH_DIR,.}/multirun/${roboicl_path:${embodiment.name}-${model.name}}
    subdir: ${roboicl_path:${hydra.job.override_dirname}}
  job_logging:
    root:
      level: WARNING    # keep simulator and GL libraries' INFO chatter out of the console
  job:
    name: roboicl      # the log file is roboicl.log
    chdir: false
    config:
      override_dirname:
        # A key on the command line must not name the run directory, and a budget must not either:
        # raising one and rerunning the same command resumes the same run directory.
        # Nor where the episodes run (executor, concurrency) or the store the driver pins for workers.
        exclude_keys: [model.api_key, concurrency, executor, executor.address, executor.num_cpus, executor.env,
                       demo_store, budget.max_calls, budget.max_input_tokens,
                       budget.max_cost_usd, budget.run_max_cost_usd, budget.max_consecutive_refusals]
  help:
    app_name: roboicl
    header: |
      RoboICL: a frozen multimodal model controls robots by in-context learning.

      usage: python -m roboicl_core [COMMAND] [key=value ...]      (short form: roboicl ...)

      commands:
        run (default)   evaluate a model on tasks x layouts: python -m roboicl_core embodiment=franka shots=3
        record          record scripted demonstrations: record embodiment=bimanual task=build_tower episodes=3
                        (+append=true adds more; +repair=true keeps a damaged store's good ones)
        export          the stored demonstrations as LeRobot v3.0 or robomimic data:
                        export embodiment=franka task=lift export.format=lerobot|robomimic export.out=DIR
        report RUN_DIR  rebuild summary.md, results.csv/json and the plots of a run (a sweep's: comparison.md)
        view RUN_DIR    write (--serve: serve) the HTML episode viewer; view SWEEP_DIR: the sweep page
        plugins         list the loaded plugins and what each registers
      Each command's own page (its knobs, an example, where its output goes): python -m roboicl_core COMMAND --help

      main knobs:
        embodiment=franka|bimanual  task=NAME or tasks=[a,b] or tasks=all  layouts=N or [0,3]
        model=scripted|litellm|replay (model.name=openai/gpt-4.1-mini ...)  shots=K  blocks_per_demo=J
        memory=anchored|anchored_append|first_recent|full|none  memory_slots=B  horizon=auto|H
        step_limit=T  seed=S  concurrency=N  video=true|false  budget.max_cost_usd=...  gate=none|jev
        executor=local|ray (episodes on a Ray cluster)  tracking.mlflow=true  tracking.wandb=true
      Sweeps: -m memory=anchored,first_recent (Hydra multirun; on a Ray cluster: hydra/launcher=ray_cluster).
      Print the composed config: --cfg job. Shell completion: eval "$$(python -m roboicl_core -sc install=bash)".
    footer: |
      Every setting above can be overridden as key=value; a new key needs +key=value.
    template: |
      ${hydra.help.header}
      == Configuration groups ==
      Compose your configuration from those groups (group=option)

      $APP_CONFIG_GROUPS

      == Config ==
      Override anything in the config (foo.bar=value)

      $CONFIG

      ${hydra.help.footer}
  callbacks:
    gather_results:
      _target_: roboicl_core.hydra_callbacks.GatherResults
    redact_secrets:
      _target_: roboicl_core.hydra_callbacks.RedactSecrets
