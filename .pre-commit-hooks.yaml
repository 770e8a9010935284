# pre-commit hook for other repositories:
#   repos:
#   - repo: https://github.com/<owner>/ppme
#     rev: <tag or commit>
#     hooks:
#     - id: ppme-lint
- id: ppme-lint
  name: ppme-lint
  description: "Check ppme particle programs: names, types, units, stability, liveness."
  entry: ppme-lint
  language: python
  files: \.ppme$
