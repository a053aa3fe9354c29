# The checks of `make lint`, run by `pre-commit` before each commit (`pre-commit install` once).
# Local hooks on the project's own venv (`make setup`), so the versions are the ones `make lint` uses;
# each hook checks the whole tree, as `make lint` does, not only the staged files.
repos:
  - repo: local
    hooks:
      - id: ruff-check
        name: ruff check
        entry: .venv/bin/ruff check hil plant_emulator tests tools
        language: system
        pass_filenames: false
        types_or: [python, pyi]
      - id: ruff-format
        name: ruff format --check
        entry: .venv/bin/ruff format --check hil plant_emulator tests tools
        language: system
        pass_filenames: false
        types_or: [python, pyi]
      - id: mypy
        name: mypy (strict; paths from pyproject [tool.mypy])
        entry: .venv/bin/mypy
        language: system
        pass_filenames: false
        types_or: [python, pyi, toml]
      - id: lint-imports
        name: lint-imports (the package graph's contracts)
        entry: .venv/bin/lint-imports --no-cache
        language: system
        pass_filenames: false
        types_or: [python, toml]
