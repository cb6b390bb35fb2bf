#!/usr/bin/env bash
# deploy_lint_test: the Containerfile, the Kubernetes manifests and the shell scripts of deploy/
# (and the test scripts of tests/), with the linters Debian packages: yamllint (YAML, --strict
# with deploy/yamllint.yaml) and ShellCheck (the maintainer scripts as POSIX sh, the others as
# bash). Debian has no Containerfile linter (hadolint) and no Kubernetes schema checker
# (kubeconform, kubeval), so check_deploy_files.py checks the rules that matter here (its
# docstring lists them).
set -euo pipefail

deploy="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
fail() { echo "deploy_lint_test: FAIL: $*" >&2; exit 1; }

command -v yamllint >/dev/null 2>&1 || fail "yamllint not found (Debian package yamllint, deploy/debian-packages.txt)"
command -v shellcheck >/dev/null 2>&1 || fail "shellcheck not found (Debian package shellcheck, deploy/debian-packages.txt)"
/usr/bin/python3 -c 'import yaml' 2>/dev/null || fail "python3-yaml not installed"

yamllint --strict -c "$deploy/yamllint.yaml" "$deploy/k8s" "$deploy/yamllint.yaml" || fail "yamllint"
shellcheck -s sh "$deploy/debian/postinst" "$deploy/debian/prerm" "$deploy/debian/postrm" \
  || fail "shellcheck: maintainer scripts"
shellcheck -x "$deploy"/tests/*.sh || fail "shellcheck: deploy/tests"
src="$(cd "$deploy/.." && pwd)"
shellcheck -x "$src"/tests/*.sh "$src"/tests/tls/*.sh || fail "shellcheck: tests/"
/usr/bin/python3 "$deploy/tests/check_deploy_files.py" "$deploy" || fail "check_deploy_files.py"
echo "deploy_lint_test: yamllint, shellcheck and check_deploy_files.py pass"
