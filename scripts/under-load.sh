#!/usr/bin/env bash
# The README's test command, RUNS times in a row, on a busy machine: two CPU-bound
# loops and a realtime fleet of AGENTS agents (its own prefix, restarted whenever
# it ends) run beside it the whole time (docs/reliability.md, "Under load").
#
#   scripts/under-load.sh            # 3 runs beside a 100-agent fleet (issue 10)
#   scripts/under-load.sh 1 25       # the short version: 1 run, 25 agents
#
# Run it from a clean clone; it builds first. Exit 0 when every run passed.
set -uo pipefail
cd "$(dirname "$0")/.."
runs=${1:-3}
agents=${2:-100}
cargo build --release --workspace >/dev/null 2>&1 || { echo "build failed"; exit 1; }
cfg=$(mktemp --suffix=.toml)
sed 's/^\[queue\]/[global]\nprefix = "agvload_"\n\n[queue]/' configs/performance.toml >"$cfg"
pids=()
cleanup() {
    for p in "${pids[@]}"; do kill "$p" 2>/dev/null; done
    pkill -INT -f "orchestrator run $cfg" 2>/dev/null
    sleep 2
    rm -f "$cfg"
}
trap cleanup EXIT
for _ in 1 2; do (while :; do :; done) & pids+=($!); done
(while :; do
    target/release/orchestrator run "$cfg" --agents "$agents" --clock realtime \
        --quiet --out "$(mktemp -d)" >/dev/null 2>&1
done) & pids+=($!)
sleep 5
passed=0
for i in $(seq 1 "$runs"); do
    start=$(date +%s)
    if cargo test --release --workspace >"/tmp/under-load-$i.log" 2>&1; then
        passed=$((passed + 1)); verdict=passed
    else
        verdict="FAILED (log: /tmp/under-load-$i.log)"
    fi
    echo "run $i of $runs: $verdict in $(( $(date +%s) - start )) s"
done
echo "$passed of $runs runs passed beside 2 busy loops and a realtime fleet of $agents agents"
[ "$passed" -eq "$runs" ]
