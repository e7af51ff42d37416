# Episodes run on this machine: one after another, or `concurrency` at once in worker processes.
name: local
