"""Mission files: schema (pydantic, the one source of truth), validation with file:line:col
messages, the tip-target approach planner, and the flattened plan the executor runs."""
