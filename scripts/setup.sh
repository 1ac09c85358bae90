#!/usr/bin/env bash
# Sets up everything OpenHype needs on a fresh Debian machine: system packages, then a virtual
# environment in .venv with the package and its test extras. Safe to run again.
set -euo pipefail
cd "$(dirname "$0")/.."

# open3d's import needs libusb; libgl/libglib are needed by some wheels' shared objects; the viewer's
# browser tests drive Debian's chromium through Playwright (which is never allowed to download a browser);
# gcc builds the CPU rasteriser's pair-list kernel on first use (without it the slower torch path runs).
packages=(libusb-1.0-0 libgomp1 chromium gcc)
missing=()
for package in "${packages[@]}"; do
  dpkg -s "$package" >/dev/null 2>&1 || missing+=("$package")
done
if [ ${#missing[@]} -gt 0 ]; then
  if [ "$(id -u)" -eq 0 ]; then apt_get="apt-get"; else apt_get="sudo apt-get"; fi
  $apt_get update -qq
  DEBIAN_FRONTEND=noninteractive $apt_get install -y -qq "${missing[@]}"
fi

python=${PYTHON:-python3}
if [ ! -x .venv/bin/python ]; then
  "$python" -m venv .venv
fi
.venv/bin/python -m pip install -q --upgrade pip
.venv/bin/python -m pip install -q -e ".[clip,sam,dev,ray]"
echo "OpenHype is set up in .venv (try: .venv/bin/openhype --help)"
