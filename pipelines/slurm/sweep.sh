#!/usr/bin/env bash
# `make sweep-slurm`: the sweep SCENES × METHODS × SEEDS at one preset as Slurm jobs.
#
# One job per scene makes its data and prep; one job per run (`make score` of that scene,
# method and seed) depends on it with `sbatch --dependency=afterok:<prep job>`, so no run
# starts before its scene is prepared and a failed prep cancels that scene's runs only
# (--kill-on-invalid-dep). A last job, after all of them whatever their end
# (afterany), writes the sweep's report (pipelines/slurm/sweep_report.sh) to
# <workdir>/sweep-<preset>.log. Why sbatch dependencies rather than `srun` under
# `make -j`: the scheduler holds the whole graph, so nothing has to stay logged in for
# the hours a study takes, jobs queue and backfill like any other, and a job's failure is
# Slurm's record (sacct) as well as ours.
#
# Each job asks for the preset's [resources] (cpus, mem_gb, minutes) and runs with
# RAYON_NUM_THREADS=cpus, as a local `make sweep` does, so both give the same bits. A
# run's output goes to <run>/sweep.log; a failed run leaves <run>/sweep.failed. The jobs
# run `make` in this directory, which must be on a filesystem the nodes share. Job ids
# go to <workdir>/sweep-<preset>.jobs (id, scene, method, run directory).
#
# Options: --workdir --scenes --methods --seeds ("-" = the preset's seed) --preset --mode
# --split, --partition P, --wait (block until the report is written; exit as it did).
set -euo pipefail
workdir=work scenes=checkers methods="nerf scale_raw scale_pe mipnerf" seeds=- preset=cpu
mode=exact split=test partition= wait=0
while [ $# -gt 0 ]; do
  case "$1" in
    --workdir) workdir=$2; shift ;;
    --scenes) scenes=$2; shift ;;
    --methods) methods=$2; shift ;;
    --seeds) seeds=$2; shift ;;
    --preset) preset=$2; shift ;;
    --mode) mode=$2; shift ;;
    --split) split=$2; shift ;;
    --partition) partition=$2; shift ;;
    --wait) wait=1 ;;
    *) echo "sweep.sh: unknown argument '$1' (see the header of $0)" >&2; exit 2 ;;
  esac
  shift
done
command -v sbatch >/dev/null || { echo "sweep.sh: sbatch not found: is Slurm installed (and SLURM_CONF set)?" >&2; exit 2; }
toml=pipelines/presets/$preset.toml
[ -f "$toml" ] || { echo "sweep.sh: --preset: no $toml" >&2; exit 2; }
res() { # field default: the preset's [resources] field
  local v
  v=$(sed -n '/^\[resources\]/,/^\[/s/^'"$1"' *= *\([0-9]*\).*/\1/p' "$toml")
  echo "${v:-$2}"
}
cpus=$(res cpus 1) mem=$(res mem_gb 2) minutes=$(res minutes 30)
suffix=$([ "$mode" = exact ] || echo "-$mode")
mkdir -p "$workdir"
jobs=$workdir/sweep-$preset.jobs
: >"$jobs"
common=(--parsable --cpus-per-task="$cpus" --mem="${mem}G" --time="$minutes" --chdir="$PWD")
[ -n "$partition" ] && common+=(--partition="$partition")
vars="preset=$preset mode=$mode split=$split WORKDIR=$workdir"
all=() runs=()
for s in $scenes; do
  mkdir -p "$workdir/$s"
  prep=$(sbatch "${common[@]}" --job-name="prep:$s" --output="$workdir/$s/prep.log" \
    --wrap="RAYON_NUM_THREADS=$cpus make --no-print-directory prep scene=$s $vars")
  echo "$prep $s prep $workdir/$s/prep$suffix" >>"$jobs"
  all+=("$prep")
  for m in $methods; do
    for k in $seeds; do
      k=${k#-}
      run=$workdir/$s/$m/$preset$suffix${k:+-seed$k}
      mkdir -p "$run"; rm -f "$run/sweep.failed"
      id=$(sbatch "${common[@]}" --job-name="$s:$m:${k:-preset}" --output="$run/sweep.log" \
        --dependency="afterok:$prep" --kill-on-invalid-dep=yes \
        --wrap="RAYON_NUM_THREADS=$cpus make --no-print-directory score scene=$s method=$m seed=$k $vars \
          || { echo \"failed: see $run/sweep.log\" > $run/sweep.failed; exit 1; }")
      echo "$id $s $m $run" >>"$jobs"
      all+=("$id")
    done
  done
done
for k in $seeds; do k=${k#-}; runs+=("$preset$suffix${k:+-seed$k}"); done
deps=$(IFS=:; echo "${all[*]}")
report=$workdir/sweep-$preset.log
rid=$(sbatch --parsable --cpus-per-task=1 --mem=1G --time=30 --chdir="$PWD" \
  ${partition:+--partition="$partition"} --job-name="report:$preset" --output="$report" \
  --dependency="afterany:$deps" \
  --wrap="pipelines/slurm/sweep_report.sh --workdir $workdir --scenes '$scenes' --methods '$methods' --runs '${runs[*]}' --split $split --prep-suffix '$suffix'")
echo "$rid report - $report" >>"$jobs"
echo "submitted ${#all[@]} jobs (+1 report job $rid), $cpus CPU(s), ${mem} GiB, $minutes min each; ids in $jobs"
echo "follow: squeue; when done: cat $report; sacct -j $(IFS=,; echo "${all[*]},$rid")"
if [ $wait = 1 ]; then
  while squeue -h -j "$rid" 2>/dev/null | grep -q .; do sleep 2; done
  cat "$report"
  state=$(sacct -n -X -j "$rid" -o State | tr -d ' ')
  [ "$state" = COMPLETED ]
fi
