# Any litellm text model as the reuse judge: one typed question per segment boundary, a JSON-schema
# answer {approve, probability, reason}. `gate=jev_llm gate.model=openai/gpt-4.1-nano`.
# Sees proprioception, tracking, controller events, the plan note and the next rows; never RGB.
name: jev_llm
model: null                     # litellm model string (openai/..., anthropic/..., ollama_chat/...)
threshold: 0.7                  # approve only when the model approves with at least this probability
api_base: null                  # e.g. http://localhost:11434 for Ollama
api_key_env: null               # read the key from this variable instead of the provider's usual one
api_key: null                   # a literal key, for local servers only
response_format: json_schema    # json_schema | json_object (providers without structured outputs)
temperature: null
max_output_tokens: 200
timeout_s: 30                   # per attempt; a gate that cannot answer rejects (a normal replan)
max_attempts: 2
prefilter: false                # true: skip the call when a rule-based hard condition already fails
drop_params: false
