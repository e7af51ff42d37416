# Replay the replies an earlier run recorded, call by call, offline: `model=replay model.run_dir=runs/...`.
name: replay
run_dir: ???               # the earlier run directory (holds results.jsonl and episodes/)
strict_prefix: true        # stop if a request's stable prefix differs from the recorded one
