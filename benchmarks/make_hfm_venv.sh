#!/usr/bin/env bash
# Make benchmarks/.venv-hfm: a separate Python >= 3.12 venv with HamiltonFastMarching
# (PyPI `agd` + `hfmpy`, binary wheels only for Python >= 3.12), used by
# bench_path_quality.py as the Zermelo optimum (Rander2 model), run as a subprocess.
#
#   benchmarks/make_hfm_venv.sh [PYTHON]      # PYTHON defaults to a python3.12/3.13 found on PATH or pyenv
set -euo pipefail
here="$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)"
venv="$here/.venv-hfm"
py="${1:-}"
if [[ -z "$py" ]]; then
  for cand in python3.13 python3.12 /root/.pyenv/versions/3.13.0/bin/python /root/.pyenv/versions/3.12.1/bin/python; do
    if command -v "$cand" >/dev/null 2>&1 && "$cand" 2>/dev/null -c 'import sys; sys.exit(sys.version_info < (3, 12))'; then
      py="$cand"; break
    fi
  done
fi
if [[ -z "$py" ]]; then
  echo "error: need Python >= 3.12 for the hfmpy wheels (pass its path as the first argument)" >&2
  exit 2
fi
if [[ ! -x "$venv/bin/python" ]]; then
  "$py" -m venv "$venv"
fi
"$venv/bin/python" -m pip install --quiet --upgrade pip
"$venv/bin/python" -m pip install --quiet "agd==0.2.16" "hfmpy==0.2.13.post1" "numpy>=1.26" "scipy>=1.11"
"$venv/bin/python" - <<'PY'
import agd.Eikonal as E
E.dictIn.default_mode = "cpu"
import numpy as np
hfm = E.dictIn({"model": "Rander2", "seed": [0.0, 0.0], "exportValues": 1,
                "metric": __import__("agd.Metrics", fromlist=["Rander"]).Rander(np.eye(2), np.zeros(2))})
hfm.SetRect(sides=[[-1, 1], [-1, 1]], dimx=21)
out = hfm.Run()
print("hfm venv ok: max distance on [-1,1]^2 from the centre =", float(np.max(out["values"])))
PY
