# The same checks as CI (.ci/run): ruff's lint and its formatter. `pre-commit install` once.
repos:
  - repo: https://github.com/astral-sh/ruff-pre-commit
    rev: v0.17.7
    hooks:
      - id: ruff
      - id: ruff-format
