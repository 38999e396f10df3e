#!/usr/bin/env bash
# A single-node Slurm cluster on this machine, for `make test-slurm` and for trying
# `make sweep-slurm` without a cluster: munge (authentication), MariaDB + slurmdbd
# (accounting, so that sacct works), slurmctld and one slurmd offering this machine's
# CPUs and memory, all as root with their state, configs and logs under $STATE
# (default /tmp/msnerf-slurm). Debian packages: slurm-wlm slurmdbd munge mariadb-server.
#
#   pipelines/slurm/cluster.sh start    start everything (idempotent); prints the
#                                       `export SLURM_CONF=...` to use the cluster
#   pipelines/slurm/cluster.sh stop     stop the daemons this script started
#   pipelines/slurm/cluster.sh status   sinfo
set -euo pipefail
STATE=${STATE:-/tmp/msnerf-slurm}
CLUSTER=msnerf
export SLURM_CONF=$STATE/etc/slurm.conf

need() {
  for b in "$@"; do
    command -v "$b" >/dev/null 2>&1 || {
      echo "cluster.sh: '$b' not found: apt-get install slurm-wlm slurmdbd munge mariadb-server" >&2
      exit 2
    }
  done
}

wait_for() { # seconds, description, command...
  local t=$1 what=$2; shift 2
  for _ in $(seq 1 $((t * 4))); do "$@" >/dev/null 2>&1 && return 0; sleep 0.25; done
  echo "cluster.sh: $what did not come up in ${t}s; see the logs in $STATE/log" >&2
  exit 1
}

alive() { [ -f "$1" ] && kill -0 "$(cat "$1")" 2>/dev/null; }

start() {
  need munged mungekey mariadbd mariadb-install-db slurmdbd slurmctld slurmd sinfo sacctmgr
  mkdir -p "$STATE"/{etc,log,run,munge,db,spool/ctld,spool/d}
  chmod 700 "$STATE/munge"
  # munge: a key of its own, on the default socket (where every Slurm command looks).
  [ -f "$STATE/munge/munge.key" ] || mungekey --create --keyfile="$STATE/munge/munge.key"
  chmod 600 "$STATE/munge/munge.key"
  if ! alive "$STATE/run/munged.pid"; then
    mkdir -p /run/munge
    munged --key-file="$STATE/munge/munge.key" \
      --pid-file="$STATE/run/munged.pid" --log-file="$STATE/log/munged.log" \
      --seed-file="$STATE/munge/munged.seed" --force
  fi
  # MariaDB for slurmdbd, on a socket of its own (no TCP).
  if [ ! -d "$STATE/db/mysql" ]; then
    mariadb-install-db --user=root --datadir="$STATE/db" --auth-root-authentication-method=socket \
      >"$STATE/log/mariadb-install.log" 2>&1
  fi
  if ! alive "$STATE/run/mariadb.pid"; then
    setsid mariadbd --user=root --datadir="$STATE/db" --socket="$STATE/run/mysql.sock" \
      --pid-file="$STATE/run/mariadb.pid" --skip-networking=0 --bind-address=127.0.0.1 \
      --port=3307 --log-error="$STATE/log/mariadb.log" </dev/null >/dev/null 2>&1 &
    wait_for 30 MariaDB mariadb --socket="$STATE/run/mysql.sock" -e 'select 1'
    mariadb --socket="$STATE/run/mysql.sock" -e "
      CREATE USER IF NOT EXISTS 'slurm'@'localhost' IDENTIFIED BY 'slurm';
      CREATE USER IF NOT EXISTS 'slurm'@'127.0.0.1' IDENTIFIED BY 'slurm';
      GRANT ALL ON slurm_acct_db.* TO 'slurm'@'localhost';
      GRANT ALL ON slurm_acct_db.* TO 'slurm'@'127.0.0.1';"
  fi
  local cpus mem
  cpus=$(nproc)
  mem=$(( $(awk '/MemTotal/ {print $2}' /proc/meminfo) / 1024 - 1024 ))
  cat >"$STATE/etc/slurmdbd.conf" <<CONF
AuthType=auth/munge
DbdHost=localhost
DbdPort=6829
SlurmUser=root
LogFile=$STATE/log/slurmdbd.log
PidFile=$STATE/run/slurmdbd.pid
StorageType=accounting_storage/mysql
StorageHost=127.0.0.1
StoragePort=3307
StorageUser=slurm
StoragePass=slurm
StorageLoc=slurm_acct_db
CONF
  chmod 600 "$STATE/etc/slurmdbd.conf"
  cat >"$SLURM_CONF" <<CONF
ClusterName=$CLUSTER
SlurmctldHost=localhost
SlurmctldPort=6827
SlurmdPort=6828
SlurmUser=root
SlurmdUser=root
AuthType=auth/munge
CredType=cred/munge
StateSaveLocation=$STATE/spool/ctld
SlurmdSpoolDir=$STATE/spool/d
SlurmctldPidFile=$STATE/run/slurmctld.pid
SlurmdPidFile=$STATE/run/slurmd.pid
SlurmctldLogFile=$STATE/log/slurmctld.log
SlurmdLogFile=$STATE/log/slurmd.log
ProctrackType=proctrack/linuxproc
TaskPlugin=task/none
MpiDefault=none
ReturnToService=2
SchedulerType=sched/backfill
SelectType=select/cons_tres
SelectTypeParameters=CR_CPU_Memory
AccountingStorageType=accounting_storage/slurmdbd
AccountingStorageHost=localhost
AccountingStoragePort=6829
JobAcctGatherType=jobacct_gather/linux
JobCompType=jobcomp/none
MinJobAge=3600
NodeName=localhost NodeHostname=localhost CPUs=$cpus RealMemory=$mem State=UNKNOWN
PartitionName=local Nodes=localhost Default=YES MaxTime=INFINITE State=UP
CONF
  alive "$STATE/run/slurmdbd.pid" || SLURM_CONF=$SLURM_CONF slurmdbd
  wait_for 30 slurmdbd timeout 5 sacctmgr -n list cluster
  timeout 10 sacctmgr -n list cluster | grep -qw "$CLUSTER" ||
    timeout 10 sacctmgr -i add cluster "$CLUSTER" >/dev/null
  alive "$STATE/run/slurmctld.pid" || slurmctld -f "$SLURM_CONF"
  alive "$STATE/run/slurmd.pid" || slurmd -f "$SLURM_CONF" -N localhost
  wait_for 60 "the node" sh -c "sinfo -h -o %T | grep -qE '^(idle|mixed|allocated)'"
  sinfo
  echo "export SLURM_CONF=$SLURM_CONF"
}

stop() {
  for d in slurmd slurmctld slurmdbd mariadb munged; do
    local pf=$STATE/run/$d.pid
    if alive "$pf"; then
      kill "$(cat "$pf")"
      for _ in $(seq 1 40); do alive "$pf" || break; sleep 0.25; done
    fi
  done
  echo "stopped the cluster in $STATE"
}

case "${1:-}" in
  start) start ;;
  stop) stop ;;
  status) sinfo ;;
  *) echo "usage: $0 start|stop|status (state in \$STATE, default /tmp/msnerf-slurm)" >&2; exit 2 ;;
esac
