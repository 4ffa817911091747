# pre-commit for this repository (pre-commit install; runs on every commit). The tools run from the project's
# own .venv (make test or make lint creates it), so their versions are the ones pinned in pyproject.toml.
repos:
  - repo: local
    hooks:
      - id: ruff
        name: ruff (lint)
        entry: .venv/bin/python -m ruff check --force-exclude
        language: system
        types: [python]
      - id: mypy
        name: mypy (the package)
        entry: .venv/bin/python -m mypy
        language: system
        pass_filenames: false
        files: ^reference_impl/myosolid/
      - id: spec-fresh
        name: generated spec is fresh (spec/generate.py --check)
        entry: .venv/bin/python spec/generate.py --check
        language: system
        pass_filenames: false
        files: ^(spec/|schema/|reference_impl/myosolid/_codes\.py|reference_impl/myosolid/_validate\.py)
      - id: conformance-fresh
        name: conformance corpus is fresh (tests/conformance/generate.py --check)
        entry: .venv/bin/python tests/conformance/generate.py --check
        language: system
        pass_filenames: false
        files: ^(tests/conformance/|reference_impl/myosolid/)
      - id: catalogue-canonical
        name: catalogue, example and valid corpus documents in canonical form
        entry: .venv/bin/myosolid format --check
        language: system
        files: ^(muscles|tests/conformance/valid|spec/1\.0/examples)/.*\.myosolid\.json$
