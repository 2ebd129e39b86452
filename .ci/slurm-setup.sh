#!/usr/bin/env bash
# Installs a single-machine Slurm (controller, node daemon, client tools) and munge from Debian, for the
# ignored test `cargo test -p xtask --test slurm -- --ignored`, which starts its own daemons on its own
# configuration. Needs root on Debian or Ubuntu; does nothing when everything is already there.
set -euo pipefail
need=(munged slurmctld slurmd sbatch squeue scontrol sinfo scancel sacct)
missing() {
  for b in "${need[@]}"; do
    command -v "$b" >/dev/null 2>&1 || PATH="$PATH:/usr/sbin:/sbin" command -v "$b" >/dev/null 2>&1 || return 0
  done
  return 1
}
if ! missing; then
  echo "slurm-setup: slurm and munge already installed"
  exit 0
fi
if [ "$(id -u)" -ne 0 ]; then
  echo "slurm-setup: needs root (apt-get install slurm-wlm munge)" >&2
  exit 1
fi
start=$(date +%s)
export DEBIAN_FRONTEND=noninteractive
# The test runs its own daemons; the packages' services are kept from starting during the install so none
# is left holding the default ports or munge socket. An existing policy is left as it is.
policy=/usr/sbin/policy-rc.d
if [ ! -e "$policy" ]; then
  printf '#!/bin/sh\nexit 101\n' >"$policy"
  chmod +x "$policy"
  trap 'rm -f "$policy"' EXIT
fi
pkgs=(slurm-wlm munge)
# A fresh machine may have no package lists yet.
if ! apt-get install -y -qq --no-install-recommends "${pkgs[@]}" >/dev/null 2>&1; then
  apt-get update -qq
  apt-get install -y -qq --no-install-recommends "${pkgs[@]}" >/dev/null
fi
if missing; then
  echo "slurm-setup: installed ${pkgs[*]}, but one of ${need[*]} is still missing" >&2
  exit 1
fi
echo "slurm-setup: installed ${pkgs[*]} in $(( $(date +%s) - start )) s"
