# pre-commit install  (then every commit runs these; `pre-commit run --all-files` runs them on the tree)
repos:
  - repo: https://github.com/astral-sh/ruff-pre-commit
    rev: v0.17.7
    hooks:
      - id: ruff
      - id: ruff-format
  - repo: local
    hooks:
      - id: mypy
        name: mypy (basic)
        entry: .venv/bin/mypy
        language: system
        pass_filenames: false
