#!/usr/bin/env bash
# A single-node Slurm cluster on localhost for the tests: `up` installs Debian's slurm-wlm and
# munge when missing (as root), then starts munged, slurmctld and slurmd with a key, sockets,
# state and a configuration of their own in $MBRL_SLURM_DIR (default /tmp/mbrl-slurm);
# `down` stops them. Both are idempotent. `up` prints the line that points Slurm's tools at
# this cluster: export SLURM_CONF=…
#
# Settings that make it work as root in a VM without systemd or cgroups: process tracking by
# /proc (proctrack/linuxproc), no task plugin, no accounting storage (so `sacct` has no data;
# `scontrol show job` lists finished array tasks for MinJobAge seconds).
set -euo pipefail
DIR=${MBRL_SLURM_DIR:-/tmp/mbrl-slurm}
CONF=$DIR/slurm.conf

running() { [[ -f $1 ]] && kill -0 "$(cat "$1")" 2>/dev/null; }

up() {
  if ! command -v slurmctld >/dev/null || ! command -v munged >/dev/null; then
    if [[ $(id -u) != 0 ]]; then
      echo "slurm-cluster: slurm-wlm and munge are not installed and this is not root: cannot install them" >&2
      exit 1
    fi
    echo "slurm-cluster: installing slurm-wlm and munge" >&2
    DEBIAN_FRONTEND=noninteractive apt-get install -y -q slurm-wlm munge >/dev/null \
      || { apt-get update -q >/dev/null && DEBIAN_FRONTEND=noninteractive apt-get install -y -q slurm-wlm munge >/dev/null; }
  fi
  mkdir -p "$DIR/state" "$DIR/spool" "$DIR/munge"
  chmod 700 "$DIR/munge"
  if [[ ! -s $DIR/munge/munge.key ]]; then
    dd if=/dev/urandom of="$DIR/munge/munge.key" bs=1024 count=1 status=none
    chmod 400 "$DIR/munge/munge.key"
  fi
  local node cpus mem
  node=$(hostname -s)
  cpus=$(nproc)
  # Leave the OS some memory: Slurm refuses a node that has less than it declares.
  mem=$(( $(awk '/MemTotal/ {print int($2/1024)}' /proc/meminfo) * 9 / 10 ))
  cat > "$CONF" <<CONF
ClusterName=mbrl-test
SlurmctldHost=$node
SlurmUser=root
SlurmdUser=root
AuthType=auth/munge
CredType=cred/munge
AuthInfo=socket=$DIR/munge/munge.socket
StateSaveLocation=$DIR/state
SlurmdSpoolDir=$DIR/spool
SlurmctldPidFile=$DIR/slurmctld.pid
SlurmdPidFile=$DIR/slurmd.pid
SlurmctldLogFile=$DIR/slurmctld.log
SlurmdLogFile=$DIR/slurmd.log
SlurmctldPort=16817
SlurmdPort=16818
ProctrackType=proctrack/linuxproc
TaskPlugin=task/none
JobAcctGatherType=jobacct_gather/none
AccountingStorageType=accounting_storage/none
MpiDefault=none
ReturnToService=2
SchedulerType=sched/backfill
SelectType=select/cons_tres
SelectTypeParameters=CR_Core_Memory
MinJobAge=600
KillWait=30
NodeName=$node CPUs=$cpus RealMemory=$mem State=UNKNOWN
PartitionName=test Nodes=$node Default=YES MaxTime=INFINITE State=UP
CONF
  if ! running "$DIR/munged.pid"; then
    munged --force --socket="$DIR/munge/munge.socket" --key-file="$DIR/munge/munge.key" \
      --pid-file="$DIR/munged.pid" --log-file="$DIR/munged.log" --seed-file="$DIR/munge/munge.seed"
  fi
  export SLURM_CONF=$CONF
  running "$DIR/slurmctld.pid" || slurmctld -f "$CONF"
  running "$DIR/slurmd.pid" || slurmd -f "$CONF"
  # Wait until the node takes jobs.
  for _ in $(seq 1 60); do
    if sinfo -h -o '%T' 2>/dev/null | grep -qE '^(idle|mixed|allocated)'; then
      echo "export SLURM_CONF=$CONF"
      return 0
    fi
    sleep 0.5
  done
  echo "slurm-cluster: the node did not come up; see $DIR/slurmctld.log and $DIR/slurmd.log" >&2
  exit 1
}

down() {
  for d in slurmd slurmctld munged; do
    if running "$DIR/$d.pid"; then
      kill "$(cat "$DIR/$d.pid")" || true
    fi
  done
  for d in slurmd slurmctld munged; do
    for _ in $(seq 1 50); do running "$DIR/$d.pid" || break; sleep 0.1; done
  done
  echo "slurm-cluster: stopped" >&2
}

case ${1:-} in
  up) up ;;
  down) down ;;
  *) echo "usage: $0 up|down" >&2; exit 2 ;;
esac
