#!/usr/bin/env bash
# Set up (if needed) and run the main job: generate the built-in synthetic fluorescent scene,
# train fluonerf on it, evaluate under novel lights, and render a relit result. CPU-sized by default.
set -euo pipefail
ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
source "$ROOT/scripts/setup_env.sh"
cd "$ROOT"
exec fluonerf-demo "$@"
