#!/usr/bin/env bash
# `make test-slurm`: the Slurm sweep against a real Slurm, a single-node cluster on this
# machine (pipelines/slurm/cluster.sh; Debian's slurm-wlm, slurmdbd, munge and
# mariadb-server are installed when missing and this runs as root). Runs the same tiny
# sweep (scene checkers, nerf and mipnerf, seeds 0 1 2) as Slurm jobs and locally with
# make -j2, then checks that both end with the same runs succeeded and failed, that
# every successful run's renders and scores are the same bit for bit, and that Slurm's
# accounting (sacct) agrees with the sweep's report. Prints sinfo and the jobs' sacct
# lines. A few minutes on 2 cores.
set -euo pipefail
cd "$(dirname "$0")/../.."
pkgs="slurm-wlm slurmdbd munge mariadb-server"
if ! command -v slurmctld >/dev/null || ! command -v slurmdbd >/dev/null ||
   ! command -v munged >/dev/null || ! command -v mariadbd >/dev/null; then
  if [ "$(id -u)" = 0 ] && command -v apt-get >/dev/null; then
    apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq $pkgs
  else
    echo "test-slurm: needs $pkgs (apt-get install $pkgs, as root)" >&2; exit 2
  fi
fi
pipelines/slurm/cluster.sh start
export SLURM_CONF=${STATE:-/tmp/msnerf-slurm}/etc/slurm.conf
root=work/test-slurm
rm -rf "$root"
methods="nerf mipnerf"
seeds="0 1 2"
sweep=(SCENES=checkers "METHODS=$methods" "SEEDS=$seeds" preset=tiny)
echo "== Slurm sweep"
status=0
make --no-print-directory sweep-slurm "${sweep[@]}" WORKDIR=$root/slurm SLURM_FLAGS=--wait || status=$?
echo "== local sweep (make -j2)"
lstatus=0
make --no-print-directory -j2 sweep "${sweep[@]}" WORKDIR=$root/local || lstatus=$?
echo "== sinfo"
sinfo
echo "== sacct"
ids=$(awk '{print $1}' $root/slurm/sweep-tiny.jobs | paste -sd,)
sacct -j "$ids" -X -o JobID,JobName%24,Partition,AllocCPUS,State,ExitCode,Elapsed
fail=0
check() { echo "FAIL: $*" >&2; fail=1; }
[ $status = $lstatus ] || check "the Slurm sweep exited $status, the local one $lstatus"
n_ok=0
# The sweep's runs by name: a glob over checkers/*/ would also take compare/, the report.
for run in $(for m in $methods; do for k in $seeds; do echo "$m/tiny-seed$k"; done; done); do
  d=$root/local/checkers/$run
  other=$root/slurm/checkers/$run
  if [ -f "$d/scores.json" ] && [ ! -f "$d/sweep.failed" ]; then
    [ -f "$other/scores.json" ] && [ ! -f "$other/sweep.failed" ] || { check "$other failed, $d did not"; continue; }
    for f in "$d"/render/test/*.exr; do
      cmp -s "$f" "$other/render/test/${f##*/}" || check "$f and its Slurm twin differ"
    done
    # scores.json names its own directories; everything else must be equal.
    python3 - "$d/scores.json" "$other/scores.json" <<'PY' || check "$d/scores.json differs"
import json, sys
a, b = (json.load(open(p)) for p in sys.argv[1:])
for k in ("prep", "render"):
    a.pop(k); b.pop(k)
sys.exit(a != b)
PY
    n_ok=$((n_ok + 1))
  else
    [ -f "$other/sweep.failed" ] || check "$d failed, $other did not"
  fi
done
# Slurm's record agrees with ours: a run's job FAILED exactly when the sweep says so.
while read -r id s m run; do
  [ "$m" = prep ] || [ "$s" = report ] && continue
  state=$(sacct -n -X -j "$id" -o State | tr -d ' ')
  if [ -f "$run/sweep.failed" ]; then want=FAILED; else want=COMPLETED; fi
  [ "$state" = "$want" ] || check "job $id ($run): sacct says $state, the sweep $want"
done <$root/slurm/sweep-tiny.jobs
[ $n_ok -gt 0 ] || check "no run succeeded"
if [ $fail = 0 ]; then
  echo "test-slurm: ok: $n_ok successful runs identical bit for bit (renders and scores) on Slurm and locally"
fi
exit $fail
