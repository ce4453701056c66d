# expect: a mission file is a mapping
- do: preflight  # <-- error
