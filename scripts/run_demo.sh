#!/usr/bin/env bash
# scripts/run_demo.sh — the main job.
#   1. scripts/setup.sh.
#   2. The simulated UR5e workcell (MuJoCo) runs EPISODES seeded episodes of every task with the
#      scripted expert in the loop through ROS 2 (camera -> topics -> robot) and prints the
#      success table (scripts/evaluate.py). Once trained weights ship in models/, the node
#      replaces the expert here.
#   3. `target/release/pdfactor node --params config/sim.yaml` in the
#   background (log: out/demo/node.log) and `scripts/ros_harness.py mock --count N` in the
#   foreground, printing each KeyframeAction. Both on a random free ROS domain id.
#   Stops the node on exit or Ctrl-C.
# Usage: scripts/run_demo.sh [--count N] [--episodes N] [--params FILE] [--no-setup] [-- extra mock args]
#   --count N     actions to wait for (default 5; 0 = run until Ctrl-C)
#   --episodes N  simulated expert episodes per task (default 2; 0 = skip)
set -euo pipefail
ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
cd "$ROOT"

COUNT=5
EPISODES=2
PARAMS=config/sim.yaml
SETUP=1
MOCK_ARGS=()
while [[ $# -gt 0 ]]; do
    case "$1" in
        --count) COUNT="$2"; shift 2 ;;
        --episodes) EPISODES="$2"; shift 2 ;;
        --params) PARAMS="$2"; shift 2 ;;
        --no-setup) SETUP=0; shift ;;
        --) shift; MOCK_ARGS=("$@"); break ;;
        -h|--help) sed -n '2,14p' "$0" | sed 's/^# \{0,1\}//'; exit 0 ;;
        *) echo "run_demo.sh: unknown argument $1" >&2; exit 2 ;;
    esac
done

[[ $SETUP == 1 ]] && scripts/setup.sh
# shellcheck source=scripts/env.sh
source scripts/env.sh
[[ -x target/release/pdfactor ]] || { echo "target/release/pdfactor missing: run scripts/setup.sh" >&2; exit 1; }


ROS_DOMAIN_ID="$(.venv/bin/python scripts/ros_harness.py free-domain)"
export ROS_DOMAIN_ID
if [[ $EPISODES -gt 0 ]]; then
    echo "demo: simulated workcell, expert through ROS 2, $EPISODES episode(s) per task"
    mkdir -p out/demo
    .venv/bin/python scripts/evaluate.py --policy expert --episodes "$EPISODES" --seed 0 \
        --tasks pick_place_bowl press_button stack_blocks open_drawer pick_any_block \
        --realtime-factor 3 --json out/demo/expert_eval.json
fi
mkdir -p out/demo
LOG="$ROOT/out/demo/node.log"
echo "demo: ROS_DOMAIN_ID=$ROS_DOMAIN_ID, node log $LOG"

NODE_PID=""
cleanup() {
    local rc=$?
    trap - EXIT INT TERM
    if [[ -n $NODE_PID ]] && kill -0 "$NODE_PID" 2>/dev/null; then
        kill -INT "$NODE_PID" 2>/dev/null || true
        for _ in $(seq 50); do kill -0 "$NODE_PID" 2>/dev/null || break; sleep 0.1; done
        kill -0 "$NODE_PID" 2>/dev/null && { echo "demo: node ignores SIGINT, killing it"; kill -KILL "$NODE_PID"; }
        wait "$NODE_PID" 2>/dev/null || true
    fi
    if [[ $rc != 0 && $rc != 130 && -f $LOG ]]; then echo "--- last lines of $LOG"; tail -n 30 "$LOG"; fi
    exit "$rc"
}
trap cleanup EXIT
INTERRUPTED=""
trap 'INTERRUPTED=1' INT TERM

# Background jobs of a script inherit SIGINT as ignored: restore the default for both.
env --default-signal=INT,TERM target/release/pdfactor node --params "$PARAMS" > "$LOG" 2>&1 &
NODE_PID=$!
env --default-signal=INT,TERM .venv/bin/python scripts/ros_harness.py mock --count "$COUNT" "${MOCK_ARGS[@]}" &
MOCK_PID=$!

# Wait for the mock (it prints the actions); stop early if the node dies or on Ctrl-C.
while [[ -z $INTERRUPTED ]] && kill -0 "$MOCK_PID" 2>/dev/null; do
    if ! kill -0 "$NODE_PID" 2>/dev/null; then
        sleep 0.3 || true  # a Ctrl-C reaches the node too: let the trap tell the two apart
        [[ -n $INTERRUPTED ]] && break
        wait "$NODE_PID" && node_rc=0 || node_rc=$?
        NODE_PID=""
        kill -INT "$MOCK_PID" 2>/dev/null || true
        wait "$MOCK_PID" 2>/dev/null || true
        echo "demo: the node exited ($node_rc) before the mock got $COUNT actions" >&2
        exit 1
    fi
    sleep 0.2 || true
done
if [[ -n $INTERRUPTED ]]; then
    kill -INT "$MOCK_PID" 2>/dev/null || true
    wait "$MOCK_PID" 2>/dev/null || true
    echo "demo: interrupted"
    exit 130
fi
wait "$MOCK_PID"
