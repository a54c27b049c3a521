#!/usr/bin/env bash
# Make sure the system tools the tests need are present: the arm-none-eabi
# toolchain with newlib (firmware build, PIL) and cppcheck. Installs them from
# Debian's packages when we are root; otherwise says exactly what to install.
set -euo pipefail
PKGS="gcc-arm-none-eabi libnewlib-arm-none-eabi binutils-arm-none-eabi cppcheck"
missing=""
command -v arm-none-eabi-gcc >/dev/null 2>&1 || missing="yes"
command -v cppcheck >/dev/null 2>&1 || missing="yes"
# newlib: the nano specs file comes with libnewlib-arm-none-eabi
if command -v arm-none-eabi-gcc >/dev/null 2>&1; then
  [ -e "$(arm-none-eabi-gcc -print-file-name=nano.specs)" ] || missing="yes"
fi
[ -z "$missing" ] && exit 0
if [ "$(id -u)" = "0" ] && command -v apt-get >/dev/null 2>&1; then
  echo "installing $PKGS (Debian packages)"
  export DEBIAN_FRONTEND=noninteractive
  apt-get update -qq
  apt-get install -y -qq $PKGS >/dev/null
  exit 0
fi
echo "missing system packages; as root run:" >&2
echo "  apt-get update && apt-get install -y $PKGS" >&2
exit 1
