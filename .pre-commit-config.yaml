# pre-commit (https://pre-commit.com): `pre-commit install` once, after `make setup`. The hooks
# are local (repo: local) and run the venv's pinned tools, as `make lint` does: remote hook
# repositories cannot be fetched here.
repos:
  - repo: local
    hooks:
      - id: ruff
        name: ruff
        entry: .venv/bin/ruff check --force-exclude
        language: system
        types: [python]
      - id: mypy
        name: mypy (the packages of mypy.ini)
        # mypy checks the packages mypy.ini lists, whole: the files staged only start it.
        entry: .venv/bin/mypy
        language: system
        types: [python]
        files: ^src/cndsc_(core|analysis|tools)/
        pass_filenames: false
