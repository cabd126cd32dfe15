#!/usr/bin/env bash
# The first check on a CUDA machine (a few minutes; within 10): the device-parametrized tests
# (pytest -m gpu), then benchmarks/gpu_check.py's table of CPU-versus-CUDA agreement and times.
# Arguments go to gpu_check.py (e.g. --quick).  Without CUDA it stops at once with exit status 2.
set -euo pipefail
cd "$(dirname "$0")/.."
if ! python -c "import sys, torch; sys.exit(0 if torch.cuda.is_available() else 1)"; then
    echo "gpu_check.sh: CUDA not available; run it on a CUDA machine" \
         "(or: python -m benchmarks.gpu_check --device cpu --quick, the smoke test)" >&2
    exit 2
fi
python -c "import torch; print('torch', torch.__version__, 'CUDA', torch.version.cuda, \
torch.cuda.get_device_name())"
python -m pytest -q -rs -p no:cacheprovider -m gpu
python -m benchmarks.gpu_check --device cuda "$@"
