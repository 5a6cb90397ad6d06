#!/usr/bin/env bash
# `srsv sweep slurm` against a real single-node Slurm: installs munge, slurmctld, slurmd and the
# Slurm client from Debian's packages when absent, starts the daemons by hand (no systemd) with
# a config in target/slurm/, runs the Slurm tests of tests/slurm.rs (a tiny sweep submitted,
# run and reported; a task stopped with SIGTERM mid-run and finished by a resubmission; a dry
# run), and stops the daemons by PID. Needs root (CI is root). Fails loudly, never skips.
#
#   scripts/slurm-test.sh
set -euo pipefail
cd "$(dirname "$0")/.."
[[ $(id -u) -eq 0 ]] || { echo "error: scripts/slurm-test.sh starts Slurm's daemons and needs root" >&2; exit 1; }

if ! command -v slurmctld >/dev/null || ! command -v slurmd >/dev/null || ! command -v sbatch >/dev/null || ! command -v munged >/dev/null; then
    echo "== installing munge and Slurm (Debian packages)"
    apt-get update -qq
    DEBIAN_FRONTEND=noninteractive apt-get install -y -qq munge slurmctld slurmd slurm-client >/dev/null
fi

work="$PWD/target/slurm"
rm -rf "$work"
mkdir -p "$work/state" "$work/spool" "$work/log" "$work/run"
host=$(hostname -s)
cpus=$(nproc)
mem=$(slurmd -C 2>/dev/null | sed -n 's/.*RealMemory=\([0-9]*\).*/\1/p')
mem=$(( ${mem:-4000} > 8000 ? 8000 : ${mem:-4000} ))
conf="$work/slurm.conf"
cat > "$conf" <<CONF
ClusterName=srsvtest
SlurmctldHost=$host(127.0.0.1)
SlurmUser=root
AuthType=auth/munge
MpiDefault=none
ProctrackType=proctrack/linuxproc
TaskPlugin=task/none
ReturnToService=2
SlurmctldPidFile=$work/run/slurmctld.pid
SlurmdPidFile=$work/run/slurmd.pid
StateSaveLocation=$work/state
SlurmdSpoolDir=$work/spool
SlurmctldLogFile=$work/log/slurmctld.log
SlurmdLogFile=$work/log/slurmd.log
SchedulerType=sched/backfill
SelectType=select/cons_tres
SelectTypeParameters=CR_Core
JobAcctGatherType=jobacct_gather/none
AccountingStorageType=accounting_storage/none
NodeName=$host NodeAddr=127.0.0.1 CPUs=$cpus RealMemory=$mem State=UNKNOWN
PartitionName=debug Nodes=ALL Default=YES MaxTime=INFINITE State=UP
CONF
export SLURM_CONF="$conf"

cleanup() {
    for pid in "$work/run/slurmd.pid" "$work/run/slurmctld.pid"; do
        [[ -f $pid ]] && kill "$(cat "$pid")" 2>/dev/null || true
    done
    [[ -n ${munged_pid:-} ]] && kill "$munged_pid" 2>/dev/null || true
}
trap cleanup EXIT

echo "== starting munged, slurmctld, slurmd"
mkdir -p /run/munge /var/log/munge /var/lib/munge
[[ -f /etc/munge/munge.key ]] || { mungekey --create 2>/dev/null || /usr/sbin/create-munge-key -f; }
chown -R munge:munge /run/munge /var/log/munge /var/lib/munge /etc/munge
if ! munge -n 2>/dev/null | unmunge >/dev/null 2>&1; then
    runuser -u munge -- /usr/sbin/munged
fi
munged_pid=$(pgrep -u munge munged | head -1 || true)
munge -n | unmunge >/dev/null
slurmctld -f "$conf"
slurmd -f "$conf"
for _ in $(seq 60); do
    sinfo -h -o %T 2>/dev/null | grep -q idle && break
    sleep 1
done
sinfo -h -o %T | grep -q idle || { echo "error: the Slurm node did not come up:" >&2; tail -20 "$work/log/"*.log >&2; exit 1; }
sinfo

echo "== cargo test --release --workspace --test slurm -- --ignored"
SRSV_SLURM_TEST=1 cargo test --release --workspace --test slurm -- --ignored --test-threads 1
