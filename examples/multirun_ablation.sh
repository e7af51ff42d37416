#!/usr/bin/env bash
# A paper ablation as a Hydra multirun: anchored memory against first + recent at K=1, J=B=12, plus
# anchored_append (conf/experiment/memory_selector.yaml), on the Franka Panda's PickPlaceCan task (its demonstrations are long
# enough for J=12 windows of H=5 at the Panda's 1 cm bound; Lift's, about 42 steps, are not).
#
#   bash examples/multirun_ablation.sh                              # offline scripted model, 2 layouts
#   bash examples/multirun_ablation.sh layouts=5 model=litellm model.name=anthropic/claude-sonnet-4-5
#   bash examples/multirun_ablation.sh hydra/launcher=joblib        # jobs in parallel (pip install "roboicl[joblib]")
#   bash examples/multirun_ablation.sh memory=anchored,first_recent,gripper_events   # + the example plugin's selector
#
# Any further argument is a Hydra override; one that names the swept key (memory=...) replaces the
# experiment's sweep. Each job writes its own run directory under multirun/<embodiment>-<model>/,
# named by its overrides, and the sweep ends with comparison.md / comparison.json beside them (one
# row per job: Overall, task means, calls, tokens). Rerunning the same command resumes: finished
# episodes are skipped. Other sweeps work the same way: -m shots=0,1,2,3, experiment=context_allocation.
set -euo pipefail
PYTHON=${PYTHON:-python}
exec "$PYTHON" -m roboicl_core -m experiment=memory_selector embodiment=franka task=pick_place_can "$@"
