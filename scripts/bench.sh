#!/usr/bin/env bash
# Set up (if needed) and run the benchmark: fluonerf against W-NeRF and RGB-NeRF, error against
# time, the paper's five findings. Quick preset into outputs/bench-quick unless told otherwise
# (e.g. `bash scripts/bench.sh --preset default` writes outputs/bench-default).
set -euo pipefail
ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
source "$ROOT/scripts/setup_env.sh"
cd "$ROOT"
preset=quick
args=("$@")
for ((i = 0; i < ${#args[@]}; i++)); do
    [[ "${args[$i]}" == "--preset" && $((i + 1)) -lt ${#args[@]} ]] && preset="${args[$((i + 1))]}"
done
[[ " $* " == *" --preset "* ]] || set -- --preset "$preset" "$@"
[[ " $* " == *" --output-dir "* ]] || set -- "$@" --output-dir "outputs/bench-$preset"
exec fluonerf-bench "$@"
