# pre-commit hooks for projects that keep Myosolid muscle documents (see validators/README.md)
- id: myosolid-validate
  name: validate Myosolid muscle documents
  description: Runs the Myosolid validator on changed *.myosolid.json files (exit 1 on errors).
  entry: myosolid validate
  language: python
  files: \.myosolid\.json$
- id: myosolid-validate-strict
  name: validate Myosolid muscle documents (strict profile)
  description: As myosolid-validate, and fails on warnings too (catalogue-grade documents).
  entry: myosolid validate --strict
  language: python
  files: \.myosolid\.json$
- id: myosolid-format
  name: check canonical form of Myosolid muscle documents
  entry: myosolid format --check
  language: python
  files: \.myosolid\.json$
