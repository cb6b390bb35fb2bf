# yamllint configuration for deploy/ (deploy_lint_test runs yamllint --strict with it).
---
extends: default
rules:
  line-length:
    max: 110
  truthy:
    check-keys: false
  octal-values:
    forbid-implicit-octal: false
