# pre-commit hooks: `pip install -e '.[test]' && pre-commit install` (see CONTRIBUTING.md).
# Local hooks on the environment's ruff (the version the test extra installs), so the hooks and
# tests/test_style.py agree and nothing is fetched from the network. Settings: pyproject.toml.
repos:
  - repo: local
    hooks:
      - id: ruff-check
        name: ruff check
        entry: ruff check --force-exclude
        language: system
        types_or: [python, pyi]
        require_serial: true
      - id: ruff-format
        name: ruff format
        entry: ruff format --force-exclude
        language: system
        types_or: [python, pyi]
        require_serial: true
