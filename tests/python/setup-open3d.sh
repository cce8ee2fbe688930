#!/usr/bin/env bash
# Creates the Python environment `usip bench` compares against (Open3D's ISS), the same one
# .ci/run makes: .ci/venv with open3d-cpu. Then: USIP_PYTHON=.ci/venv/bin/python usip bench
set -euo pipefail
cd "$(dirname "$0")/../.."
python3 -m venv .ci/venv
.ci/venv/bin/pip install -q open3d-cpu
.ci/venv/bin/python -c "import open3d; print('open3d', open3d.__version__)"
