#!/bin/bash
# A realtime shift with the memory of every process sampled as it goes
# (docs/performance.md, "A whole shift"):
#
#   scripts/shift-memory.sh [MINUTES] [OUT_DIR] [-- extra orchestrator args]
#
# Plays configs/shift.toml on the realtime clock with products released for
# MINUTES (default 30), samples the resident memory (RSS) of the orchestrator,
# the supervisor and every agent every 10 s into OUT_DIR/memory.csv, and prints
# how far each grew after the first minute (the shift's claim: within 10 %).
# Needs a release build (cargo build --release --workspace) and ps.
set -u
minutes=${1:-30}
out=${2:-results/shift-memory}
shift $(( $# < 2 ? $# : 2 ))
[ "${1:-}" = "--" ] && shift
here=$(cd "$(dirname "$0")/.." && pwd)
bin=${AGV_BIN_DIR:-$here/target/release}/orchestrator
[ -x "$bin" ] || { echo "no $bin: cargo build --release --workspace first" >&2; exit 2; }
rm -rf "$out"
mkdir -p "$(dirname "$out")"
"$bin" run "$here/configs/shift.toml" --engine processes --clock realtime \
  --set "shift.duration_s=$((minutes * 60))" \
  --set "scenario.time_limit_s=$((minutes * 60 + 900))" \
  --quiet --out "$out" "$@" &
pid=$!
trap 'kill -TERM $pid 2>/dev/null; wait $pid' INT TERM
csv=$(mktemp)
echo "t_s,orchestrator_kb,supervisor_kb,agents_kb_mean,agents_kb_max" > "$csv"
t0=$(date +%s)
while kill -0 $pid 2>/dev/null; do
  ps --ppid $pid -o rss=,args= > "$csv.ps" 2>/dev/null
  o=$(ps -o rss= -p $pid | tr -d ' ')
  s=$(grep -m1 'supervisor' "$csv.ps" | awk '{print $1}')
  a=$(grep '/agent \|orchestrator agent ' "$csv.ps" |
      awk '{s+=$1; if ($1>m) m=$1; n++} END {if (n) printf "%.0f,%d", s/n, m; else printf ","}')
  [ -n "$o" ] && echo "$(( $(date +%s) - t0 )),$o,${s:-},$a" >> "$csv"
  sleep 10
done
wait $pid; rc=$?
rm -f "$csv.ps"
[ -d "$out" ] && mv "$csv" "$out/memory.csv"
echo "orchestrator exit $rc; memory every 10 s: $out/memory.csv"
python3 - "$out/memory.csv" <<'EOF'
import csv, sys
rows = [r for r in csv.DictReader(open(sys.argv[1])) if r["orchestrator_kb"]]
first = [r for r in rows if int(r["t_s"]) >= 60]
if not first:
    sys.exit("shorter than a minute: nothing to compare")
for key in ["orchestrator_kb", "supervisor_kb", "agents_kb_mean", "agents_kb_max"]:
    vals = [float(r[key]) for r in first if r[key]]
    if vals:
        base, top = vals[0], max(vals)
        print(f"{key:16} at 1 min {base:8.0f} KB, max after {top:8.0f} KB: {100 * (top - base) / base:+.1f} %")
EOF
exit $rc
