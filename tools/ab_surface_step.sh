#!/usr/bin/env bash
# Side-by-side CPU time of the implicit surface step (tools/bench_surface_step.py), alternating a
# baseline checkout and this working tree, ROUNDS pairs (default 3):
#
#     git worktree add --detach /tmp/base a4b8485
#     bash tools/ab_surface_step.sh /tmp/base [ROUNDS]
#
# The baseline runs with this tree's .venv and PYTHONPATH=BASE (so BASE needs no venv of its own); a
# baseline older than tools/bench_surface_step.py needs that script copied in (5808c61 has the one
# that imports tools/report_surface_tension.py). Prints one line per pair: CPU ms per step of each.
set -euo pipefail
base="$(cd "$1" && pwd)"
rounds="${2:-3}"
here="$(cd "$(dirname "$0")/.." && pwd)"
py="$here/.venv/bin/python"
for r in $(seq 1 "$rounds"); do
  b=$(cd "$base" && PYTHONPATH="$base" "$py" tools/bench_surface_step.py --nc 8 --steps 6 | grep "CPU time" | awk '{print $5}')
  n=$(cd "$here" && "$py" tools/bench_surface_step.py --nc 8 --steps 6 | grep "CPU time" | awk '{print $5}')
  echo "pair $r: base $b ms, this $n ms, load $(cut -d' ' -f1 /proc/loadavg)"
done
