#!/usr/bin/env bash
# The [dds] extra on a Raspberry Pi (Raspberry Pi OS / Debian bookworm arm64): the package
# index has no aarch64 wheel of the cyclonedds binding, and Debian's Cyclone DDS C library is
# older than the 11.x the binding needs, so this builds Cyclone DDS C from a source checkout
# of the binding's version into PREFIX and then compiles the binding's sdist against it into
# the venv of scripts/pi-setup.sh. Not part of CI (docs/ros2.md, "[dds] on a Pi").
#
#   scripts/pi-dds.sh CYCLONE_SRC [--prefix DIR] [--venv DIR] [--jobs N]
#
# CYCLONE_SRC: eclipse-cyclonedds/cyclonedds checked out at the tag of the version pinned in
# requirements-dev.lock (11.0.1); PREFIX default /opt/cyclonedds; venv default .venv; jobs
# default 2 (a Pi 4 has 4 cores but 2-4 GB: two compilers at a time stay in memory).
# Left out of the C build, as QR01 uses none of them: the IDL compiler (QR01's px4_msgs are
# Python classes, src/qr01/hw/dds/px4_msgs.py), ddsperf, and DDS Security with OpenSSL (a lab
# that wants DDS Security installs libssl-dev and drops -DENABLE_SECURITY=OFF -DENABLE_SSL=OFF).
# Prints one `pi-dds: key=value` line per step with its wall time.
set -euo pipefail
src=
prefix=/opt/cyclonedds
venv=.venv
jobs=2
while [ $# -gt 0 ]; do
  case "$1" in
    --prefix) prefix="$2"; shift ;;
    --venv) venv="$2"; shift ;;
    --jobs) jobs="$2"; shift ;;
    -*) echo "usage: $0 CYCLONE_SRC [--prefix DIR] [--venv DIR] [--jobs N]" >&2; exit 2 ;;
    *) src="$1" ;;
  esac
  shift
done
cd "$(dirname "$0")/.."
[ -n "$src" ] || { echo "usage: $0 CYCLONE_SRC [--prefix DIR] [--venv DIR] [--jobs N]" >&2; exit 2; }
[ -f "$src/package.xml" ] || { echo "pi-dds: $src is not a Cyclone DDS checkout (no package.xml)" >&2; exit 2; }
[ -x "$venv/bin/python" ] || { echo "pi-dds: no venv at $venv (run scripts/pi-setup.sh first)" >&2; exit 2; }
want=$(sed -n 's/^cyclonedds==\([0-9.]*\).*/\1/p' requirements-dev.lock)
have=$(sed -n 's:.*<version>\(.*\)</version>.*:\1:p' "$src/package.xml" | head -n 1)
[ -n "$want" ] || { echo "pi-dds: requirements-dev.lock pins no cyclonedds" >&2; exit 2; }
if [ "$have" != "$want" ]; then
  echo "pi-dds: $src is Cyclone DDS $have, the binding is $want: check out tag $want" >&2
  exit 2
fi
need=()
for p in build-essential cmake python3-dev; do
  dpkg -s "$p" >/dev/null 2>&1 || need+=("$p")
done
if [ ${#need[@]} -gt 0 ]; then
  if [ "$(id -u)" = 0 ]; then
    t0=$(date +%s)
    apt-get update -qq
    DEBIAN_FRONTEND=noninteractive apt-get install -y -qq --no-install-recommends "${need[@]}"
    echo "pi-dds: apt_s=$(( $(date +%s) - t0 ))"
  else
    echo "first: sudo apt-get install ${need[*]}" >&2
    exit 1
  fi
fi

build="$src/build-qr01"
t0=$(date +%s)
cmake -S "$src" -B "$build" -DCMAKE_BUILD_TYPE=Release -DCMAKE_INSTALL_PREFIX="$prefix" \
  -DBUILD_IDLC=OFF -DBUILD_DDSPERF=OFF -DBUILD_EXAMPLES=OFF -DBUILD_TESTING=OFF \
  -DENABLE_SECURITY=OFF -DENABLE_SSL=OFF >"$build.configure.log"
echo "pi-dds: configure_s=$(( $(date +%s) - t0 ))"
t0=$(date +%s)
cmake --build "$build" -j "$jobs" >"$build.build.log"
cmake --install "$build" >"$build.install.log"
# the binding's setup.py takes a prefix only if it has a bin/, which holds nothing without
# the IDL compiler and ddsperf
mkdir -p "$prefix/bin"
echo "pi-dds: build_s=$(( $(date +%s) - t0 ))"

# the binding's sdist compiled against that library (its _clayer extension); the lock pins
# its dependencies to what the rest of the venv was tested with
t0=$(date +%s)
for try in 1 2 3; do
  CYCLONEDDS_HOME="$prefix" "$venv/bin/python" -m pip install -q -c requirements-dev.lock \
    --no-binary cyclonedds "cyclonedds==$want" && break
  [ "$try" = 3 ] && { echo "pi-dds: pip cannot install cyclonedds $want" >&2; exit 1; }
done
echo "pi-dds: pip_s=$(( $(date +%s) - t0 ))"
"$venv/bin/python" -c "from cyclonedds.domain import DomainParticipant; import qr01.hw.dds.px4_msgs"
echo "pi-dds: ok=1 (cyclonedds $want against $prefix)"
