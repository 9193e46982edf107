#!/usr/bin/env bash
# The Debian packages the build and the tests need, installed when missing (as root, or
# with sudo; otherwise it says which to install):
# - libclang1-14: bindgen, to build the live-capture feature (`v4l2`, the v4l crate);
# - xvfb x11-apps imagemagick xdotool: the stimulus-window tests start their own X
#   server, take screenshots with xwd and ImageMagick, and type with xdotool;
# - libx11-6 libxcursor1 libxrandr2 libxpresent1: what the window loads at run time
#   (libXpresent: frame-locked flips through the X Present extension);
# - chromium: the monitor page's test takes a headless screenshot of it.
set -euo pipefail
packages=(libclang1-14 xvfb x11-apps imagemagick xdotool libx11-6 libxcursor1 libxrandr2 libxpresent1 chromium)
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
      echo "accom needs: apt-get install ${missing[*]}" >&2
      exit 1
    fi
  fi
  echo "installing ${missing[*]}" >&2
  "${sudo[@]}" apt-get update -q > /dev/null
  DEBIAN_FRONTEND=noninteractive "${sudo[@]}" apt-get install -y -q --no-install-recommends \
    "${missing[@]}" > /dev/null
fi
