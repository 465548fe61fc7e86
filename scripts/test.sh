#!/usr/bin/env bash
# scripts/test.sh — the project's test command (CI runs it through .ci/run):
#   1. scripts/setup.sh                      (Debian packages, .venv, pdfactor_msgs + control_msgs, the editable
#                                             pdfactor-tools install, cargo build --release)
#   2. .venv/bin/ruff check scripts tests    (Python lint, pyproject.toml [tool.ruff]; any finding fails)
#   3. cargo fmt --check                     (rustfmt.toml)
#   4. cargo clippy --release --all-targets -- -D warnings
#                                            (Cargo.toml [lints]; --release reuses the build scripts and proc
#                                             macros of step 1: the dev profile would build them all again)
#   5. cargo test --release                  (all Rust tests, tests/layering.rs among them)
#   6. .venv/bin/python -m pytest tests/sim tests/train tests/ros
#                                            (MuJoCo workcell without ROS, PyTorch mirror + parity, ROS 2;
#                                             PDFACTOR_REQUIRE_BINARY=1, PDFACTOR_REQUIRE_TEXT_MODEL=1 and
#                                             PDFACTOR_REQUIRE_ROBOSUITE=1, so a missing binary, text model
#                                             or robosuite venv fails instead of skipping)
# Usage: scripts/test.sh [extra pytest args...]
set -euo pipefail
ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
cd "$ROOT"

echo "== setup"
scripts/setup.sh
# shellcheck source=scripts/env.sh
source scripts/env.sh

# Lint first: style errors show in seconds instead of after the Rust build and tests.
echo "== ruff check"
.venv/bin/ruff check scripts tests
for tool in rustfmt clippy; do
    if ! cargo "${tool/rustfmt/fmt}" --version > /dev/null 2>&1; then
        echo "cargo ${tool/rustfmt/fmt} is missing: install the Rust toolchain's $tool component (rustup component add $tool)" >&2
        exit 1
    fi
done
echo "== cargo fmt --check"
cargo fmt --check
echo "== cargo clippy"
cargo clippy --release --all-targets --quiet -- -D warnings

# In this script nothing may skip for want of a built binary, a venv or the text model.
export PDFACTOR_REQUIRE_TEXT_MODEL=1 PDFACTOR_REQUIRE_BINARY=1 PDFACTOR_REQUIRE_ROBOSUITE=1
# The Rust model's numpy and PyTorch reference-forward tests run against the project venv.
export PDFACTOR_PYTHON="$ROOT/.venv/bin/python" PDFACTOR_TORCH_PYTHON="$ROOT/.venv/bin/python"
echo "== cargo test --release"
cargo test --release

# One pytest run per suite: each directory has its own conftest.py, and test modules import
# helpers from it by name, which only resolves unambiguously when the suites run apart.
rc=0
for suite in tests/sim tests/train tests/ros; do
    echo "== pytest $suite"
    src=0
    .venv/bin/python -m pytest "$suite" -q -p no:cacheprovider "$@" || src=$?
    if [[ $src == 5 ]]; then
        # pytest: "no tests collected". Only acceptable when the suite has no test files.
        if compgen -G "$suite/test_*.py" > /dev/null; then
            echo "pytest collected no tests in $suite although it has test files" >&2
            src=5
        else
            echo "no tests in $suite"
            src=0
        fi
    fi
    [[ $src == 0 ]] || rc=$src
done
exit $rc
