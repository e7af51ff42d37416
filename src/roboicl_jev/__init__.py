"""Built-in plugin: Jev-style action-reuse gates (``gate=jev`` rule-based, ``gate=jev_llm`` any litellm text model).

Both judge from proprioception, execution tracking and the plan note only; a ``GateContext`` holds
no images, so neither gate can see RGB.
"""
