#!/usr/bin/env bash
# Regenerates src/usip_client/_proto/ from ../../proto/usip/v1/detector.proto (needs grpcio-tools).
#   ./generate.sh            write the stubs
#   ./generate.sh --check    fail when the committed stubs are stale
# PYTHON picks the interpreter (default: the repository's CI venv, else python3).
set -euo pipefail
cd "$(dirname "$0")"
default=python3
[ -x ../../.ci/venv/bin/python ] && default=../../.ci/venv/bin/python
exec "${PYTHON:-$default}" tools/stubs.py "$@"
