#!/usr/bin/env bash
# scripts/setup.sh — prepare a (fresh) Debian machine to build, run and test pdfactor.
#
#   scripts/setup.sh            # everything, then `cargo build --release`
#   scripts/setup.sh --no-rust  # everything except the Rust build
#   scripts/setup.sh --force    # ignore the stamp files and redo every step
#
# Steps (each skipped when already done; stamps live in .venv/.pdfactor-stamps/):
#   1. Debian packages (only the missing ones; `apt-get update` once, only if needed)
#   2. .venv with CPython 3.11 (`python3`) and the pins of scripts/requirements.txt and
#      scripts/requirements-train.txt (PyTorch for the trainer and the parity tests)
#   3. rewrite of the manylinux build paths in the ROS wheels' CMake files
#   4. build + install of the interface packages msg/ (pdfactor_msgs), interfaces/control_msgs
#      (the FollowJointTrajectory subset of control_msgs) and interfaces/tf2_msgs (TFMessage, for
#      /tf_static) into .venv, no colcon (no PyPI wheel ships control_msgs or tf2_msgs)
#   5. editable install of the project's Python (pyproject.toml: scripts/sim, scripts/pdfactor_train,
#      evaluate, ros_harness, ...) into .venv, so they import without sys.path edits
#   6. .venv-robosuite: robosuite 1.5.2 with mujoco 3.3.0 (scripts/requirements-robosuite.txt), the
#      physics of the robosuite cell (scripts/robosuite_cell.py); its own venv for its mujoco
#   7. `cargo build --release` (separate step; skip with --no-rust)
# Run as root (or with the Debian packages already installed). Idempotent.
set -euo pipefail

ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
VENV="$ROOT/.venv"
STAMPS="$VENV/.pdfactor-stamps"
REQS="$ROOT/scripts/requirements.txt"
MSG_BUILD="$ROOT/build/pdfactor_msgs"
CONTROL_MSGS_BUILD="$ROOT/build/control_msgs"
TF2_MSGS_BUILD="$ROOT/build/tf2_msgs"
RS_VENV="$ROOT/.venv-robosuite"

# Headless MuJoCo rendering (EGL/llvmpipe or OSMesa) + a C/C++ toolchain for the msg build.
APT_PACKAGES=(g++ make libegl1 libegl-mesa0 libgl1-mesa-dri libosmesa6)

DO_RUST=1
FORCE=0
for arg in "$@"; do
    case "$arg" in
        --no-rust) DO_RUST=0 ;;
        --force) FORCE=1 ;;
        -h|--help) sed -n '2,21p' "${BASH_SOURCE[0]}" | sed 's/^# \{0,1\}//'; exit 0 ;;
        *) echo "setup.sh: unknown argument: $arg" >&2; exit 2 ;;
    esac
done

T0=$SECONDS
say() { printf '[setup %3ds] %s\n' "$((SECONDS - T0))" "$*"; }
die() { printf '[setup] ERROR: %s\n' "$*" >&2; exit 1; }

# hash of files (contents and names) -> stdout
hash_files() { (cd "$ROOT" && sha256sum "$@" | sha256sum | cut -d' ' -f1); }
stamp_ok() { [[ $FORCE == 0 && -f "$STAMPS/$1" && "$(cat "$STAMPS/$1")" == "$2" ]]; }
stamp_write() { mkdir -p "$STAMPS"; echo "$2" > "$STAMPS/$1"; }

# Runs a command quietly, showing its log only on failure.
run_logged() {
    local log="$1"; shift
    mkdir -p "$(dirname "$log")"
    if ! "$@" > "$log" 2>&1; then
        tail -n 60 "$log" >&2
        die "command failed: $* (full log: $log)"
    fi
}

step_apt() {
    local missing=() p
    for p in "${APT_PACKAGES[@]}"; do
        dpkg-query -W -f='${Status}' "$p" 2>/dev/null | grep -q 'install ok installed' || missing+=("$p")
    done
    if [[ ${#missing[@]} == 0 ]]; then
        say "debian packages: all present"
        return
    fi
    if [[ $(id -u) != 0 ]]; then
        say "WARNING: missing Debian packages (${missing[*]}) and not root: install them by hand"
        return
    fi
    say "debian packages: installing ${missing[*]}"
    export DEBIAN_FRONTEND=noninteractive
    # Update the lists only when installing from the current ones fails (or there are none).
    if ! apt-get install -y -q --no-install-recommends "${missing[@]}" > "$ROOT/build/apt.log" 2>&1; then
        run_logged "$ROOT/build/apt-update.log" apt-get update -q
        run_logged "$ROOT/build/apt.log" apt-get install -y -q --no-install-recommends "${missing[@]}"
    fi
}

step_sysctl() {
    # FastDDS participants ask for 4 MB socket buffers (scripts/fastdds_profile.xml);
    # the kernel silently caps them at net.core.{r,w}mem_max.
    local want=4194304 key cur
    for key in net.core.rmem_max net.core.wmem_max; do
        cur=$(sysctl -n "$key" 2>/dev/null || echo 0)
        if (( cur < want )); then
            if sysctl -q -w "$key=$want" 2>/dev/null; then
                say "sysctl: $key $cur -> $want"
            else
                say "WARNING: $key=$cur < $want and cannot be raised: large Rust->rclpy samples may be lost"
            fi
        fi
    done
}

step_venv() {
    local py
    py=$(command -v python3) || die "python3 not found"
    "$py" -c 'import sys; sys.exit(sys.version_info[:2] != (3, 11))' \
        || die "python3 must be CPython 3.11 (the ROS Jazzy wheels are cp311): $("$py" --version)"
    if [[ -x "$VENV/bin/python" ]] && "$VENV/bin/python" -c 'import sys; sys.exit(sys.version_info[:2] != (3, 11))' 2>/dev/null; then
        say "venv: $VENV exists"
    else
        say "venv: creating $VENV ($("$py" --version))"
        rm -rf "$VENV"
        "$py" -m venv "$VENV"
    fi

    local key
    key="$(hash_files scripts/requirements.txt scripts/requirements-train.txt)-$("$VENV/bin/python" -c 'import sys; print(sys.version)' | head -1)"
    if stamp_ok pip "$key"; then
        say "python packages: up to date"
        return
    fi
    say "python packages: installing scripts/requirements.txt + requirements-train.txt (first time ~3 min: torch)"
    run_logged "$ROOT/build/pip.log" "$VENV/bin/python" -m pip install --disable-pip-version-check \
        --no-input -q -r "$REQS" -r "$ROOT/scripts/requirements-train.txt"
    run_logged "$ROOT/build/pip-check.log" "$VENV/bin/python" -m pip check
    rm -f "$STAMPS/msgs" "$STAMPS/control_msgs" "$STAMPS/tf2_msgs"   # a reinstall may have overwritten share/ and the CMake rewrite
    stamp_write pip "$key"
}

step_cmake_paths() {
    # The ROS wheels were built in a manylinux image: their CMake exports name its Python.
    local pyinc npinc files
    pyinc=$("$VENV/bin/python" -c 'import sysconfig; print(sysconfig.get_paths()["include"])')
    npinc=$("$VENV/bin/python" -c 'import numpy; print(numpy.get_include())')
    mapfile -t files < <(grep -l '/opt/python/cp311-cp311' "$VENV"/share/*/cmake/*.cmake 2>/dev/null || true)
    if [[ ${#files[@]} == 0 ]]; then
        say "cmake paths: already rewritten"
        return
    fi
    say "cmake paths: rewriting ${#files[@]} files"
    sed -i -e "s#/opt/python/cp311-cp311/include/python3.11#${pyinc}#g" \
           -e "s#/opt/python/cp311-cp311/lib/python3.11/site-packages/numpy/_core/include#${npinc}#g" \
           "${files[@]}"
    if grep -q '/opt/python/cp311-cp311' "${files[@]}"; then
        die "unexpected /opt/python/cp311-cp311 paths remain in: $(grep -l '/opt/python/cp311-cp311' "${files[@]}" | head -3)"
    fi
}

msgs_import_ok() {
    "$VENV/bin/python" -c 'from pdfactor_msgs.msg import KeyframeAction, PolicyStatus' 2>/dev/null
}

control_msgs_import_ok() {
    "$VENV/bin/python" -c 'from control_msgs.action import FollowJointTrajectory; from control_msgs.msg import JointTolerance' 2>/dev/null
}

tf2_msgs_import_ok() {
    "$VENV/bin/python" -c 'from tf2_msgs.msg import TFMessage' 2>/dev/null
}

# build_interfaces SRC BUILD: plain-cmake build + install of a rosidl package into .venv.
build_interfaces() {
    local src="$1" build="$2" cmake="$VENV/bin/cmake"
    rm -rf "$build"
    run_logged "$build.configure.log" "$cmake" -S "$src" -B "$build" \
        -DCMAKE_INSTALL_PREFIX="$VENV" -DCMAKE_PREFIX_PATH="$VENV" \
        -DPython3_EXECUTABLE="$VENV/bin/python" -DBUILD_TESTING=OFF -DCMAKE_BUILD_TYPE=Release
    run_logged "$build.build.log" "$cmake" --build "$build" -j "$(nproc)"
    run_logged "$build.install.log" "$cmake" --install "$build"
}

# interface_step STAMP NAME DIR BUILD IMPORT_OK: build the rosidl package in DIR (relative to the
# repository) into .venv unless its files and the pip install are unchanged since the last build
# and IMPORT_OK (a function) passes.
interface_step() {
    local stamp="$1" name="$2" dir="$3" build="$4" import_ok="$5" key
    key="$(hash_files $(cd "$ROOT" && find "$dir" -type f | sort))-$(cat "$STAMPS/pip" 2>/dev/null)"
    if stamp_ok "$stamp" "$key" && "$import_ok"; then
        say "$name: up to date"
        return
    fi
    say "$name: building $dir/ into .venv (~15-20 s)"
    build_interfaces "$ROOT/$dir" "$build"
    "$import_ok" || die "$name built but its Python import ($import_ok) fails"
    stamp_write "$stamp" "$key"
}

step_msgs() {
    interface_step msgs pdfactor_msgs msg "$MSG_BUILD" msgs_import_ok
    # control_msgs the same way (it needs only the ROS wheels, not pdfactor_msgs).
    interface_step control_msgs control_msgs interfaces/control_msgs "$CONTROL_MSGS_BUILD" control_msgs_import_ok
    # tf2_msgs the same way (TFMessage only; it needs geometry_msgs from the ROS wheels).
    interface_step tf2_msgs tf2_msgs interfaces/tf2_msgs "$TF2_MSGS_BUILD" tf2_msgs_import_ok
}

package_import_ok() {
    # Each module of pyproject.toml resolves to this checkout's scripts/ (found, not imported).
    # (from /, so that the current directory cannot supply a module)
    (cd / && "$VENV/bin/python" - "$ROOT/scripts" 2>/dev/null) <<'EOF'
import importlib.util, os, sys
want = os.path.realpath(sys.argv[1])
for name in ("sim", "pdfactor_train", "cdr_reference", "eval_failures", "evaluate", "record_demos", "ros_harness"):
    spec = importlib.util.find_spec(name)
    if spec is None or not os.path.realpath(spec.origin).startswith(want + os.sep):
        sys.exit(1)
EOF
}

step_package() {
    # Editable: the installed distribution points at scripts/, so edits there need no reinstall;
    # only a changed pyproject.toml (or a pip reinstall) redoes it.
    local key
    key="$(hash_files pyproject.toml)-$(cat "$STAMPS/pip" 2>/dev/null || true)"
    if stamp_ok package "$key" && package_import_ok; then
        say "pdfactor-tools: up to date (editable)"
        return
    fi
    say "pdfactor-tools: pip install --no-deps -e . (editable, scripts/)"
    run_logged "$ROOT/build/pip-package.log" "$VENV/bin/python" -m pip install --disable-pip-version-check \
        --no-input -q --no-deps --no-build-isolation -e "$ROOT"
    package_import_ok || die "pdfactor-tools installed but its modules do not resolve to $ROOT/scripts"
    stamp_write package "$key"
}

step_robosuite_venv() {
    # robosuite's physics (scripts/robosuite_server.py) runs in a venv of its own: it needs
    # mujoco 3.3.0, the project's venv has mujoco 4.
    local key
    if [[ ! -x "$RS_VENV/bin/python" ]] || ! "$RS_VENV/bin/python" -c 'import sys; sys.exit(sys.version_info[:2] != (3, 11))' 2>/dev/null; then
        say "robosuite venv: creating $RS_VENV"
        rm -rf "$RS_VENV"
        "$(command -v python3)" -m venv "$RS_VENV"
    fi
    key="$(hash_files scripts/requirements-robosuite.txt)"
    if stamp_ok robosuite "$key" && "$RS_VENV/bin/python" -c 'import robosuite' > /dev/null 2>&1; then
        say "robosuite venv: up to date"
        return
    fi
    say "robosuite venv: installing scripts/requirements-robosuite.txt (first time ~1 min)"
    run_logged "$ROOT/build/pip-robosuite.log" "$RS_VENV/bin/python" -m pip install --disable-pip-version-check \
        --no-input -q -r "$ROOT/scripts/requirements-robosuite.txt"
    run_logged "$ROOT/build/pip-robosuite-check.log" "$RS_VENV/bin/python" -m pip check
    stamp_write robosuite "$key"
}

step_check() {
    "$VENV/bin/python" - <<'EOF' || die "venv self-check failed"
import rclpy, mujoco, numpy, rosbags, PIL  # noqa: F401
import sim, pdfactor_train, evaluate, ros_harness  # noqa: F401
from rclpy.serialization import serialize_message
from pdfactor_msgs.msg import KeyframeAction, PolicyStatus
serialize_message(KeyframeAction()); serialize_message(PolicyStatus())
from control_msgs.action import FollowJointTrajectory
from control_msgs.msg import JointTolerance
serialize_message(FollowJointTrajectory.Goal(goal_tolerance=[JointTolerance(name="j", position=0.01)]))
serialize_message(FollowJointTrajectory.Result()); serialize_message(FollowJointTrajectory.Feedback())
from geometry_msgs.msg import TransformStamped
from tf2_msgs.msg import TFMessage
serialize_message(TFMessage(transforms=[TransformStamped(child_frame_id="c")]))
EOF
    say "venv check: rclpy + pdfactor_msgs + control_msgs + tf2_msgs + mujoco + pdfactor-tools import OK"
}

step_rust() {
    command -v cargo > /dev/null || die "cargo not found"
    say "rust: cargo build --release"
    (cd "$ROOT" && cargo build --release) || die "cargo build --release failed"
    say "rust: built $ROOT/target/release/pdfactor"
}

mkdir -p "$ROOT/build"
step_apt
step_sysctl
step_venv
step_cmake_paths
step_msgs
step_package
step_robosuite_venv
step_check
if [[ $DO_RUST == 1 ]]; then step_rust; else say "rust: skipped (--no-rust)"; fi
say "done. Use: source scripts/env.sh"
