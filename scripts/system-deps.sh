#!/usr/bin/env bash
# Debian packages curvelab needs beyond Python: OpenGL/EGL for off-screen rendering (VTK),
# X11 client libraries that the VTK wheel links against. Installs only what is missing.
set -euo pipefail
need=()
libs=$(ldconfig -p 2>/dev/null || true)
have_lib() { case "$libs" in *"$1"*) return 0 ;; *) return 1 ;; esac; }
have_lib 'libEGL.so.1' || need+=(libegl1)
have_lib 'libGL.so.1' || need+=(libgl1)
have_lib 'libEGL_mesa.so.0' || need+=(libegl-mesa0 libgl1-mesa-dri)
have_lib 'libX11.so.6' || need+=(libx11-6)
have_lib 'libXrender.so.1' || need+=(libxrender1)
have_lib 'libgomp.so.1' || need+=(libgomp1)
if [ ${#need[@]} -eq 0 ]; then
  exit 0
fi
if [ "$(id -u)" != 0 ] || ! command -v apt-get >/dev/null; then
  echo "curvelab needs these Debian packages: ${need[*]} (run: sudo apt-get install ${need[*]})" >&2
  exit 1
fi
echo "installing Debian packages: ${need[*]}" >&2
apt-get update -qq
DEBIAN_FRONTEND=noninteractive apt-get install -y -qq --no-install-recommends "${need[@]}" >/dev/null
