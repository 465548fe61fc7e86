#!/usr/bin/env bash
# scripts/test.sh — the project's test command (CI runs it through .ci/run):
#   1. scripts/setup.sh                      (Debian packages, .venv, pdfactor_msgs, cargo build --release)
#   2. cargo test --release                  (all Rust tests)
#   3. .venv/bin/python -m pytest tests/sim tests/train tests/ros
#                                            (MuJoCo workcell without ROS, PyTorch mirror + parity, ROS 2;
#                                             PDFACTOR_REQUIRE_BINARY=1 and PDFACTOR_REQUIRE_TEXT_MODEL=1,
#                                             so a missing binary or text model fails instead of skipping)
# Usage: scripts/test.sh [extra pytest args...]
set -euo pipefail
ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
cd "$ROOT"

echo "== setup"
scripts/setup.sh
# shellcheck source=scripts/env.sh
source scripts/env.sh

export PDFACTOR_REQUIRE_TEXT_MODEL=1
echo "== cargo test --release"
cargo test --release

echo "== pytest tests/sim tests/train tests/ros"
export PDFACTOR_REQUIRE_BINARY=1
rc=0
.venv/bin/python -m pytest tests/sim tests/train tests/ros -q -p no:cacheprovider "$@" || rc=$?
if [[ $rc == 5 ]]; then
    # pytest: "no tests collected". Only acceptable when there really are no test files.
    if compgen -G "tests/ros/test_*.py" > /dev/null || compgen -G "tests/sim/test_*.py" > /dev/null || compgen -G "tests/train/test_*.py" > /dev/null; then
        echo "pytest collected no tests although test files exist" >&2
        exit 5
    fi
    echo "no ROS tests in tests/ros"
    rc=0
fi
exit $rc
