#!/usr/bin/env bash
# Installs what VER-Sim needs and nothing that is already there; a second run takes seconds.
# System: the Vulkan software driver (Mesa lavapipe >= 24.3) when no Vulkan device is found,
# libusb for open3d, Debian's chromium for the viewer's browser test. Python: a .venv, torch==2.13.0 first (the CPU wheel), then the project.
set -euo pipefail
cd "$(dirname "$0")/.."
VENV=${VENV:-.venv}
SUDO=""; [ "$(id -u)" = 0 ] || SUDO=sudo

say() { echo "[setup] $*"; }

need_apt=()
have_pkg() { dpkg-query -W -f='${Status}' "$1" 2>/dev/null | grep -q "install ok installed"; }

# --- Vulkan: a real device or Mesa's lavapipe -------------------------------------------------
vulkan_ok() {
  # A GPU driver registers an ICD json (nvidia_icd.json, ...); Mesa's lavapipe registers lvp_icd*.json,
  # and Debian 12's own Mesa (22.3) is too old for SAPIEN: its lavapipe counts only from 24.3 on.
  local d f
  for d in /etc/vulkan/icd.d /usr/share/vulkan/icd.d /usr/local/nvidia/share/vulkan/icd.d; do
    for f in "$d"/*.json; do
      [ -e "$f" ] || continue
      case "$(basename "$f")" in
        lvp_icd*) dpkg --compare-versions "$(dpkg-query -W -f='${Version}' mesa-vulkan-drivers 2>/dev/null || echo 0)" ge 24.3 && return 0 ;;
        nvidia*|amd*|radeon*|intel*) [ -e /dev/dri ] || [ -e /dev/nvidia0 ] && return 0 ;;
      esac
    done
  done
  return 1
}
if ! vulkan_ok; then
  if [ -f /etc/debian_version ]; then
    major=$(cut -d. -f1 /etc/debian_version)
    if [ "$major" = 12 ]; then
      # Debian 12's own Mesa (22.3) is too old for SAPIEN 3; backports has 25.x.
      if ! grep -rqs bookworm-backports /etc/apt/sources.list /etc/apt/sources.list.d/; then
        say "adding the bookworm-backports suite for Mesa's Vulkan software driver"
        echo "deb http://deb.debian.org/debian bookworm-backports main" | $SUDO tee /etc/apt/sources.list.d/bookworm-backports.list >/dev/null
      fi
      say "installing mesa-vulkan-drivers from bookworm-backports (no Vulkan device found)"
      $SUDO apt-get update -qq
      DEBIAN_FRONTEND=noninteractive $SUDO apt-get install -y -qq -t bookworm-backports mesa-vulkan-drivers libvulkan1 >/dev/null
    else
      say "installing mesa-vulkan-drivers (no Vulkan device found)"
      $SUDO apt-get update -qq
      DEBIAN_FRONTEND=noninteractive $SUDO apt-get install -y -qq mesa-vulkan-drivers libvulkan1 >/dev/null
    fi
  else
    say "WARNING: no Vulkan device and not Debian: install Mesa >= 24.3 (lavapipe) by hand"
  fi
fi
# --- other system libraries ------------------------------------------------------------------
have_pkg libusb-1.0-0 || need_apt+=(libusb-1.0-0)    # open3d imports it
have_pkg libgomp1 || need_apt+=(libgomp1)
# the viewer's browser test (headless, WebGL in software); VER_SIM_NO_BROWSER=1 skips it
[ -n "${VER_SIM_NO_BROWSER:-}" ] || command -v chromium >/dev/null || need_apt+=(chromium)
if [ ${#need_apt[@]} -gt 0 ]; then
  say "installing ${need_apt[*]}"
  $SUDO apt-get update -qq
  DEBIAN_FRONTEND=noninteractive $SUDO apt-get install -y -qq "${need_apt[@]}" >/dev/null
fi

# --- Python ----------------------------------------------------------------------------------
if [ ! -x "$VENV/bin/python" ]; then
  say "creating $VENV"
  python3 -m venv "$VENV"
fi
PY="$VENV/bin/python"
if ! "$PY" -c "import torch" 2>/dev/null; then
  say "installing torch==2.13.0 (CPU wheel) first"
  "$PY" -m pip install -q torch==2.13.0
fi
stamp="$VENV/.ver-sim-installed"
if [ ! -f "$stamp" ] || [ pyproject.toml -nt "$stamp" ]; then
  say "installing the project with its dev extras"
  "$PY" -m pip install -q -e ".[dev]"
  touch "$stamp"
fi
say "ready: $VENV ($("$PY" -c 'import sapien, torch; print("sapien", sapien.__version__, "torch", torch.__version__)'))"
