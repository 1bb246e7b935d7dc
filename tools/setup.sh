#!/usr/bin/env bash
# One-time set-up, idempotent: installs the package and its test extras.
# torch is pinned first where none is present, because an unpinned torch pulls a multi-GB CUDA build.
set -euo pipefail
cd "$(dirname "$0")/.."
if ! python -c "import torch" >/dev/null 2>&1; then
  python -m pip install --quiet "torch==2.13.0"
fi
python -m pip install --quiet -e ".[test]"
