#!/usr/bin/env bash
# Installs tandem3d-ms and everything it needs on a fresh machine (safe to run again).
#  1. the Python package with its dependencies (pip, into the active python3);
#  2. a Vulkan driver when SAPIEN finds no rendering device: Mesa's software driver (lavapipe),
#     which SAPIEN accepts from Mesa 24.3 on (Debian 12: from bookworm-backports; Debian 13 and
#     recent Ubuntu: the distribution's own).
set -euo pipefail
cd "$(dirname "$0")/.."
PY="${PYTHON:-python3}"

echo "== installing tandem3d-ms (pip)"
"$PY" -m pip install --quiet --disable-pip-version-check "torch>=2.4,<2.14"
"$PY" -m pip install --quiet --disable-pip-version-check -e ".[test,bench]"

vulkan_ok() { "$PY" -c "import sapien; sapien.render.RenderMaterial()" >/dev/null 2>&1; }
if vulkan_ok; then
  echo "== Vulkan: a rendering device is available"
else
  echo "== Vulkan: no rendering device; installing Mesa's software Vulkan driver"
  SUDO=""; [ "$(id -u)" -ne 0 ] && SUDO="sudo"
  . /etc/os-release
  if [ "${ID:-}" = "debian" ] && [ "${VERSION_ID:-}" = "12" ]; then
    if ! grep -rqs "bookworm-backports" /etc/apt/sources.list /etc/apt/sources.list.d/; then
      printf 'Types: deb\nURIs: http://deb.debian.org/debian\nSuites: bookworm-backports\nComponents: main\nSigned-By: /usr/share/keyrings/debian-archive-keyring.gpg\n' \
        | $SUDO tee /etc/apt/sources.list.d/bookworm-backports.sources >/dev/null
    fi
    $SUDO apt-get update -q
    DEBIAN_FRONTEND=noninteractive $SUDO apt-get install -y -q -t bookworm-backports mesa-vulkan-drivers libvulkan1
  else  # Debian 13, Ubuntu 24.04+: the distribution's Mesa is new enough
    $SUDO apt-get update -q
    DEBIAN_FRONTEND=noninteractive $SUDO apt-get install -y -q mesa-vulkan-drivers libvulkan1
  fi
  vulkan_ok || { echo "SAPIEN still finds no Vulkan device (needs Mesa >= 24.3 or a GPU driver)" >&2; exit 1; }
fi
