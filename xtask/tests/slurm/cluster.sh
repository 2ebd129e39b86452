#!/usr/bin/env bash
# A throwaway single-node Slurm cluster for the Slurm test: `cluster.sh start DIR CTLD_PORT SLURMD_PORT`
# writes DIR/slurm.conf, starts munged, slurmctld and slurmd (all state, sockets, keys and logs under DIR)
# and waits until the node takes jobs; `cluster.sh stop DIR` stops whatever of them is running. Nothing
# outside DIR is touched, so a system munge or Slurm on the machine is neither used nor disturbed.
set -euo pipefail
PATH="$PATH:/usr/sbin:/sbin"
cmd=${1:?usage: cluster.sh start|stop DIR [CTLD_PORT SLURMD_PORT]}
dir=${2:?usage: cluster.sh start|stop DIR [CTLD_PORT SLURMD_PORT]}
dir=$(cd "$dir" && pwd)

if [ "$cmd" = stop ]; then
  export SLURM_CONF="$dir/slurm.conf"
  # Jobs first: their processes hang off slurmstepd, which outlives slurmd.
  if [ -s "$dir/run/slurmctld.pid" ] && [ -n "$(timeout 10 squeue -h 2>/dev/null)" ]; then
    timeout 10 scancel --full --quiet --user="$(id -un)" || true
    for _ in $(seq 100); do [ -z "$(timeout 10 squeue -h 2>/dev/null)" ] && break; sleep 0.1; done
  fi
  # Each daemon takes about 2 s to shut down: all at once, then whatever is left is killed.
  pids=()
  for f in "$dir/run/slurmd.pid" "$dir/run/slurmctld.pid" "$dir/munge/munged.pid"; do
    # A daemon removes its pid file as it exits.
    p=$(cat "$f" 2>/dev/null) || continue
    kill "$p" 2>/dev/null && pids+=("$p")
  done
  for _ in $(seq 100); do
    alive=()
    for p in "${pids[@]}"; do kill -0 "$p" 2>/dev/null && alive+=("$p"); done
    [ ${#alive[@]} -eq 0 ] && exit 0
    sleep 0.1
  done
  kill -9 "${alive[@]}" 2>/dev/null || true
  exit 0
fi
[ "$cmd" = start ] || { echo "cluster.sh: unknown command $cmd" >&2; exit 2; }
ctld_port=${3:?CTLD_PORT}
slurmd_port=${4:?SLURMD_PORT}

mkdir -p "$dir"/{munge,run,log,state,spool}
# munged wants its key in a folder only its user can enter, and its socket in one every user can reach.
chmod 0755 "$dir" "$dir/run"
chmod 0700 "$dir/munge"
if [ ! -s "$dir/munge/munge.key" ]; then
  dd if=/dev/urandom of="$dir/munge/munge.key" bs=1024 count=1 status=none
  chmod 0400 "$dir/munge/munge.key"
fi
sock="$dir/run/munge.socket"
munged --socket="$sock" --key-file="$dir/munge/munge.key" --pid-file="$dir/munge/munged.pid" \
  --log-file="$dir/log/munged.log" --seed-file="$dir/munge/munged.seed"

host=$(hostname -s)
cpus=$(nproc)
mem_mb=$(awk '/^MemTotal:/ { print int($2 / 1024) }' /proc/meminfo)
user=$(id -un)
cat >"$dir/slurm.conf" <<CONF
ClusterName=less-test
SlurmctldHost=$host(127.0.0.1)
SlurmctldPort=$ctld_port
SlurmdPort=$slurmd_port
SlurmUser=$user
SlurmdUser=$user
AuthType=auth/munge
AuthInfo=socket=$sock
CredType=cred/munge
StateSaveLocation=$dir/state
SlurmdSpoolDir=$dir/spool
SlurmctldPidFile=$dir/run/slurmctld.pid
SlurmdPidFile=$dir/run/slurmd.pid
SlurmctldLogFile=$dir/log/slurmctld.log
SlurmdLogFile=$dir/log/slurmd.log
SchedulerType=sched/backfill
SelectType=select/cons_tres
SelectTypeParameters=CR_Core
ProctrackType=proctrack/linuxproc
TaskPlugin=task/none
MpiDefault=none
ReturnToService=2
# The node's hardware as slurmd measures it wins over this file, so a mismatch cannot drain the node.
SlurmdParameters=config_overrides
AccountingStorageType=accounting_storage/none
JobAcctGatherType=jobacct_gather/none
JobCompType=jobcomp/none
SlurmctldTimeout=30
SlurmdTimeout=30
NodeName=$host NodeAddr=127.0.0.1 CPUs=$cpus RealMemory=$(( mem_mb * 9 / 10 )) State=UNKNOWN
PartitionName=debug Nodes=$host Default=YES MaxTime=INFINITE State=UP
CONF
export SLURM_CONF="$dir/slurm.conf"
slurmctld
slurmd -N "$host"
# Ready once the node is idle: until then a submitted job would only wait.
for _ in $(seq 300); do
  state=$(sinfo -h -n "$host" -o %T 2>/dev/null || true)
  [ "$state" = idle ] && exit 0
  sleep 0.1
done
echo "cluster.sh: node $host is '${state:-unknown}' after 30 s; logs in $dir/log" >&2
tail -n 20 "$dir"/log/*.log >&2 || true
exit 1
