#!/usr/bin/env bash
# Held-out best-of-N IoU and the hidden-handle figures of a PSSNet checkpoint, on one CPU thread.
#   scripts/eval_handle.sh CHECKPOINT [DATASET] [SAMPLES]
# CHECKPOINT: a .safetensors file (its .json beside it) or a shipped name (pssnet_mugs);
# DATASET: mugs (default) or pitchers; SAMPLES: per view (default 100).
set -euo pipefail
cd "$(dirname "$0")/.."
export OMP_NUM_THREADS=1
exec .venv/bin/python -m clasp_perception.priors.evaluate pssnet "$1" --dataset "${2:-mugs}" --views 32 \
    --samples "${3:-100}"
