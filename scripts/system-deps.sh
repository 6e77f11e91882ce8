#!/usr/bin/env bash
# Debian packages the tests need beyond Python: installed only where missing, only as root.
set -euo pipefail
need=()
# (packages are added here by the features that need them)
if [ ${#need[@]} -gt 0 ]; then
  if [ "$(id -u)" = 0 ]; then
    apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq "${need[@]}"
  else
    echo "missing system packages: ${need[*]} (install them with apt-get)" >&2
  fi
fi
