#!/usr/bin/env bash
# Set up clasp-perception in a virtual environment (default .venv in the repository).
#
#   scripts/setup.sh          # the toolkit
#   scripts/setup.sh --dev    # the toolkit and the test tools
#   scripts/setup.sh --ray    # and Ray, for `clasp eval --ray` (combines with --dev)
#
# Works as root or as a user. It checks the one system library open3d needs (libusb-1.0-0) and
# installs it with apt-get when run as root; otherwise it says what to install and stops.
# torch: a torch already in the environment is kept. Otherwise, if pip's configured local wheels
# (find-links) hold a torch wheel, e.g. a CPU build lying on this machine's disk, that one is
# installed; elsewhere pip takes the current torch release from the package index.
set -euo pipefail

root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
venv="${CLASP_VENV:-$root/.venv}"
extras=()
for arg in "$@"; do
  case "$arg" in
    --dev) extras+=(dev) ;;
    --ray) extras+=(ray) ;;
    *) echo "usage: scripts/setup.sh [--dev] [--ray]   (CLASP_VENV=DIR picks the environment)" >&2; exit 2 ;;
  esac
done

python="${PYTHON:-python3}"
have_libusb() { "$python" -c "import ctypes.util, sys; sys.exit(0 if ctypes.util.find_library('usb-1.0') else 1)"; }
if ! have_libusb; then
  if [ "$(id -u)" = 0 ] && command -v apt-get >/dev/null; then
    echo "setup: installing libusb-1.0-0 (needed by open3d)"
    apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq libusb-1.0-0 >/dev/null
  else
    echo "setup: open3d needs the system library libusb-1.0-0; install it first, e.g.:" >&2
    echo "         sudo apt-get install -y libusb-1.0-0" >&2
    exit 1
  fi
fi

[ -x "$venv/bin/python" ] || "$python" -m venv "$venv"
pip=("$venv/bin/python" -m pip --quiet)

if ! "$venv/bin/python" -c "import torch" 2>/dev/null; then
  wheels="$(mktemp -d)"
  trap 'rm -rf "$wheels"' EXIT
  if "${pip[@]}" download --no-index --no-deps --dest "$wheels" torch 2>/dev/null; then
    wheel="$(ls "$wheels"/torch-*.whl | head -n 1)"
    echo "setup: installing the local torch wheel $(basename "$wheel")"
    "${pip[@]}" install "$wheel"
  fi
fi

spec="$root"
if [ ${#extras[@]} -gt 0 ]; then spec="$root[$(IFS=,; echo "${extras[*]}")]"; fi
"${pip[@]}" install -e "$spec"
echo "setup: ready; run $venv/bin/clasp --help"
