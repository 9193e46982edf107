#!/usr/bin/env bash
# The tests: everything `cargo test --all-targets` runs. The stimulus-window tests
# (tests/display_window.rs) start their own Xvfb, take screenshots with xwd and
# ImageMagick, and type with xdotool; the window itself loads libX11, libXcursor and
# libXrandr at run time. Missing packages are installed when this runs as root (or with
# sudo); otherwise it says which to install.
set -euo pipefail
cd "$(dirname "$0")/.."
packages=(xvfb x11-apps imagemagick xdotool libx11-6 libxcursor1 libxrandr2)
missing=()
for p in "${packages[@]}"; do
  dpkg-query -W -f='${Status}' "$p" 2>/dev/null | grep -q "install ok installed" || missing+=("$p")
done
if ((${#missing[@]})); then
  sudo=()
  if [ "$(id -u)" != 0 ]; then
    if command -v sudo > /dev/null; then
      sudo=(sudo)
    else
      echo "scripts/test.sh: the window tests need: apt-get install ${missing[*]}" >&2
      exit 1
    fi
  fi
  echo "installing ${missing[*]}" >&2
  "${sudo[@]}" apt-get update -q > /dev/null
  DEBIAN_FRONTEND=noninteractive "${sudo[@]}" apt-get install -y -q --no-install-recommends \
    "${missing[@]}" > /dev/null
fi
cargo test --all-targets --locked "$@"
