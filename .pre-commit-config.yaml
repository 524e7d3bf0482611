# pre-commit hooks (https://pre-commit.com): `pip install pre-commit && pre-commit install`.
# Local hooks run the tools of the active environment (`pip install -e ".[test]"`), so the
# versions are the project's and no hook repository has to be fetched.
repos:
  - repo: local
    hooks:
      - id: ruff-check
        name: ruff check
        entry: ruff check --fix
        language: system
        types: [python]
      - id: ruff-format
        name: ruff format
        entry: ruff format
        language: system
        types: [python]
      - id: api-quality
        name: mypy and docstring checks on the public API
        entry: python -m pytest -q tests/test_api_quality.py
        language: system
        pass_filenames: false
        files: ^(suspension_study/|models/(registry|roads|metrics)\.py|optimizers/(costs|result|constraints)\.py|study/(scenarios|plugins|linear_analysis|optimize_run|export/run|sweep|force_tracking|identification|tradeoff)\.py|pyproject\.toml)
