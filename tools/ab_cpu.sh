#!/usr/bin/env bash
# Side-by-side CPU time of a benchmark script, alternating a baseline checkout and this working tree,
# ROUNDS pairs; the script's last line must be "name: X" (X = CPU ms per step):
#
#     git worktree add --detach /tmp/base 5a1e923
#     bash tools/ab_cpu.sh /tmp/base 4 tools/bench_solid_step.py --steps 6
#
# The baseline runs with this tree's .venv and PYTHONPATH=BASE (so BASE needs no venv of its own); a
# baseline older than the script needs it copied in. Prints one line per pair.
set -euo pipefail
base="$(cd "$1" && pwd)"
rounds="$2"
shift 2
here="$(cd "$(dirname "$0")/.." && pwd)"
py="$here/.venv/bin/python"
for r in $(seq 1 "$rounds"); do
  b=$(cd "$base" && PYTHONPATH="$base" "$py" "$@" | tail -1 | awk '{print $NF}')
  n=$(cd "$here" && PYTHONPATH="$here" "$py" "$@" | tail -1 | awk '{print $NF}')
  echo "pair $r: base $b, this $n, load $(cut -d' ' -f1 /proc/loadavg)"
done
