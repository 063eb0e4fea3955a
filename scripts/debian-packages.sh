#!/usr/bin/env bash
# The Debian packages the tests' external clients need beyond the Python venv, installed as
# root when missing (`make test` runs it first; the Slurm cluster has its own script):
#   librsvg2-bin  rsvg-convert, which renders the report figures to PNG as a reader's
#                 viewer does, for the layout checks (tests/python/check_figure_layout.py).
set -euo pipefail
missing=()
command -v rsvg-convert >/dev/null || missing+=(librsvg2-bin)
[[ ${#missing[@]} == 0 ]] && exit 0
if [[ $(id -u) != 0 ]]; then
  echo "debian-packages: ${missing[*]} not installed and this is not root: cannot install them" >&2
  exit 1
fi
echo "debian-packages: installing ${missing[*]}" >&2
DEBIAN_FRONTEND=noninteractive apt-get install -y -q "${missing[@]}" >/dev/null \
  || { apt-get update -q >/dev/null && DEBIAN_FRONTEND=noninteractive apt-get install -y -q "${missing[@]}" >/dev/null; }
