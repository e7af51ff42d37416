# A real VLM through litellm: `model=litellm model.name=<litellm model string>`.
# Keys come from the provider's usual variable (OPENAI_API_KEY, ANTHROPIC_API_KEY, GEMINI_API_KEY,
# ...); none for ollama/ or hosted_vllm/. A missing key fails before the first episode.
backend: litellm           # the plugin; `name` below is the model string it serves
name: openai/gpt-4.1-mini  # openai/..., anthropic/..., gemini/..., ollama/..., hosted_vllm/... (+ api_base)
api_base: null             # e.g. http://localhost:8000/v1 for vLLM, http://localhost:11434 for Ollama
api_mode: chat             # chat (Chat Completions, every provider) | responses (OpenAI Responses API)
reasoning_effort: null     # null | minimal | low | medium | high | xhigh | max (provider permitting)
max_output_tokens: null    # null: the provider's default
temperature: null          # null: the provider's default (reasoning models accept no other)
timeout_s: 600             # wall-clock deadline of one attempt, whatever the server sends
max_attempts: 3            # requests per decision; 429/5xx/timeouts/dropped connections are retried
max_requests_per_minute: null   # the run's provider budget, shared by all its workers (concurrency)
max_tokens_per_minute: null     # input tokens per minute, likewise
api_key_env: null          # read the key from this variable instead of the provider's usual one
api_key: null              # a literal key, for local servers only (never commit a real one)
drop_params: false         # true: drop parameters a provider does not support instead of failing
