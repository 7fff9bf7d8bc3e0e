#!/usr/bin/env bash
# Installs everything servocell needs on Debian 12 or 13: Mesa's Vulkan driver (lavapipe, for
# SAPIEN's CPU rendering), a virtual environment in .venv and the Python dependencies.
# Idempotent: a second run only checks.
set -euo pipefail
cd "$(dirname "$0")/.."

SUDO=""
if [ "$(id -u)" -ne 0 ]; then SUDO="sudo"; fi

mesa_ok() {
  local v
  v=$(dpkg-query -W -f='${Version}' mesa-vulkan-drivers 2>/dev/null || true)
  [ -n "$v" ] && dpkg --compare-versions "$v" ge 24.3 && dpkg -s libvulkan1 >/dev/null 2>&1
}

install_system_packages() {
  local debian_major
  debian_major=$(cut -d. -f1 /etc/debian_version 2>/dev/null || echo unknown)
  if [ "$debian_major" = "12" ]; then
    # Debian 12's Mesa (22.3) lacks VK_KHR_external_semaphore_fd; bookworm-backports has 25.x.
    local src=/etc/apt/sources.list.d/servocell-bookworm-backports.sources
    if ! grep -rqs "bookworm-backports" /etc/apt/sources.list /etc/apt/sources.list.d/; then
      local uri keyring
      uri=$(awk '/^URIs:/ && $2 ~ /debian\/?$/ {print $2; exit}' /etc/apt/sources.list.d/debian.sources 2>/dev/null || true)
      keyring=$(awk '/^Signed-By:/ {print $2; exit}' /etc/apt/sources.list.d/debian.sources 2>/dev/null || true)
      uri=${uri:-http://deb.debian.org/debian}
      keyring=${keyring:-/usr/share/keyrings/debian-archive-keyring.gpg}
      printf 'Types: deb\nURIs: %s\nSuites: bookworm-backports\nComponents: main\nSigned-By: %s\n' \
        "$uri" "$keyring" | $SUDO tee "$src" >/dev/null
    fi
    $SUDO apt-get update -q
    DEBIAN_FRONTEND=noninteractive $SUDO apt-get install -y -q -t bookworm-backports mesa-vulkan-drivers
    DEBIAN_FRONTEND=noninteractive $SUDO apt-get install -y -q libvulkan1
  else
    $SUDO apt-get update -q
    DEBIAN_FRONTEND=noninteractive $SUDO apt-get install -y -q mesa-vulkan-drivers libvulkan1
  fi
}

if mesa_ok; then
  echo "servocell: Mesa Vulkan driver present"
else
  echo "servocell: installing Mesa's Vulkan driver (lavapipe)"
  install_system_packages
  mesa_ok || { echo "servocell: mesa-vulkan-drivers >= 24.3 could not be installed" >&2; exit 1; }
fi

# Headless Chromium for the viewer's browser tests (Debian's package; Playwright drives it). Where
# none can be installed the tests say so and are skipped; nothing else needs it.
if ! command -v chromium >/dev/null 2>&1; then
  echo "servocell: installing Debian's chromium (for the viewer's browser tests)"
  if ! { $SUDO apt-get update -q && DEBIAN_FRONTEND=noninteractive $SUDO apt-get install -y -q chromium; }; then
    echo "servocell: warning: chromium could not be installed; the viewer's browser tests will be skipped" >&2
  fi
fi

# Machine-vision cameras (the `genicam` extra, in the test extra too): Aravis's GigE Vision camera
# emulator for the tests (aravis-tools), and what PyGObject, which has no wheels, builds against.
GENICAM_PACKAGES="aravis-tools libgirepository1.0-dev libcairo2-dev pkg-config gcc"
if ! command -v arv-fake-gv-camera-0.8 >/dev/null 2>&1 || ! dpkg -s libgirepository1.0-dev libcairo2-dev pkg-config gcc >/dev/null 2>&1; then
  echo "servocell: installing Aravis's camera emulator and PyGObject's build dependencies"
  $SUDO apt-get update -q
  # shellcheck disable=SC2086
  DEBIAN_FRONTEND=noninteractive $SUDO apt-get install -y -q $GENICAM_PACKAGES
fi

# Python 3.11 where there is one (the torch and torchvision wheels this project pins have files for it).
PYTHON=${PYTHON:-$(command -v python3.11 || command -v python3)}
if ! "$PYTHON" -c 'import sys; assert sys.version_info >= (3, 11)' 2>/dev/null; then
  echo "servocell: needs Python >= 3.11 (found $("$PYTHON" --version 2>&1)); set PYTHON=/path/to/python3.11" >&2
  exit 1
fi
if [ ! -x .venv/bin/python ]; then
  if ! "$PYTHON" -m venv --help >/dev/null 2>&1 || ! "$PYTHON" -c 'import ensurepip' 2>/dev/null; then
    $SUDO apt-get update -q
    DEBIAN_FRONTEND=noninteractive $SUDO apt-get install -y -q python3-venv
  fi
  "$PYTHON" -m venv .venv
fi
.venv/bin/python -m pip install -q --upgrade pip
.venv/bin/python -m pip install -q -e ".[test]"
# pip byte-compiles what it installs, not an editable project; where PYTHONDONTWRITEBYTECODE is set
# every process of the cell (and of the tests) would compile the whole project again on start
.venv/bin/python -m compileall -q -j 0 core behaviors models sim ur cell benchmarks tests >/dev/null
echo "servocell: installed into .venv"
