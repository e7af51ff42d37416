# Spending defaults for model=litellm (a paid API): selected by `optional budget: ${model}` in
# config.yaml; override any of them (`budget.max_calls=null` for unlimited).
#
# max_calls 300: the longest built-in episodes need about 80 calls (step limit 400 at H=5), and a
#   model that needs every one of its max_corrections=2 retries still fits (3 x 80 = 240); 300 only
#   stops a model that makes no progress, far below the ~3 x step_limit calls it would otherwise use.
# max_input_tokens null: max_calls already bounds tokens (calls x context window), and price is what
#   max_cost_usd bounds; set it for a quota or a local server whose price litellm does not know.
# max_cost_usd 5: a full-length episode (80 calls x ~40k input tokens, ~75 % served from the prompt
#   cache) costs about $3 on openai/gpt-4.1 or anthropic/claude-sonnet-4-5 at litellm's prices; 5
#   leaves headroom for that and stops a runaway (cache misses, a premium model, retries) early.
# run_max_cost_usd 50: ten episodes at the episode limit, e.g. `tasks=all` on the Franka (5 tasks x
#   the default 2 layouts); a larger sweep asks for an explicit, larger number.
max_calls: 300
max_input_tokens: null
max_cost_usd: 5.0
run_max_cost_usd: 50.0
