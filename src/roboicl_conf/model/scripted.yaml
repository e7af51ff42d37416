# Offline default: the task's privileged scripted expert answering through the same act tool.
# Results are labelled privileged. Noise, drift and latency emulate an imperfect, slow policy.
name: scripted
noise_m: 0.0            # std of the Gaussian translation noise per axis (metres)
noise_kind: call        # where it enters: call (one aim error per chunk), target (each row's target), row (each increment)
drift_m: 0.0            # constant per-step translation bias (metres)
latency_s: 0.0          # simulated thinking time per call (sleep)
seed: 0
attentive: null         # read receipts and correct as the instructions say (null: on when noise_m > 0)
