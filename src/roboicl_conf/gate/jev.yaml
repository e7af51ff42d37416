# Rule-based Jev-style reuse gate: after each full, event-free segment it may run the next segment of
# the same plan without a model call. Needs plan_rows > horizon (e.g. horizon=5 plan_rows=20);
# max_reused_segments (top level) caps the reused segments per plan.
# Judges proprioception, tracking residuals and the plan only; never RGB.
name: jev
threshold: 0.7                  # approve when the probability reaches this
max_position_error_m: 0.025     # per-arm EE tracking residual limit over the last segment
max_orientation_error_rad: 0.15
temperature: 0.15               # calibration: p = prod sigmoid((1 - residual/limit) / temperature)
min_remaining_rows: null        # plan rows needed for the next segment; null: a full segment (H)
gripper_change: replan          # replan | allow: a grasp/release in the next segment forces a replan
