#!/usr/bin/env bash
# The end of a sweep (make sweep, make sweep-slurm): every run's state, and for each scene
# whose runs all succeeded its compare.md (target/release/compare over the runs).
# Exits 1 if any run failed or has no scores.
set -uo pipefail
workdir=work scenes= methods= runs= split=test prep_suffix=
while [ $# -gt 0 ]; do
  case "$1" in
    --workdir) workdir=$2 ;;
    --scenes) scenes=$2 ;;
    --methods) methods=$2 ;;
    --runs) runs=$2 ;;
    --split) split=$2 ;;
    --prep-suffix) prep_suffix=$2 ;;
    *) echo "sweep_report.sh: unknown argument '$1'" >&2; exit 2 ;;
  esac
  shift 2
done
failed=0 total=0
echo
echo "sweep: $(echo $scenes | wc -w) scene(s) × $(echo $methods | wc -w) method(s) × $(echo $runs | wc -w) seed(s)"
for s in $scenes; do
  scene_ok=1
  for m in $methods; do
    for r in $runs; do
      d=$workdir/$s/$m/$r
      total=$((total + 1))
      if [ -f "$d/scores.json" ] && [ ! -f "$d/sweep.failed" ]; then
        echo "  ok      $d/scores.json"
      else
        failed=$((failed + 1)); scene_ok=0
        log=$d/sweep.log
        [ -f "$log" ] || log="$workdir/$s/prep.log (the scene's prep)"
        echo "  FAILED  $d (log: $log)"
      fi
    done
  done
  if [ $scene_ok = 1 ]; then
    m_list=$(echo $methods | tr ' ' ',')
    r_list=$(echo $runs | tr ' ' ',')
    if target/release/compare --scene-dir "$workdir/$s" --methods "$m_list" --run "$r_list" \
        --split "$split" --prep "$workdir/$s/prep$prep_suffix" > "$workdir/$s/compare.log" 2>&1; then
      echo "  report  $workdir/$s/compare.md"
    else
      echo "  FAILED  compare of $s (log: $workdir/$s/compare.log)"; failed=$((failed + 1))
    fi
  fi
done
echo "$((total - failed)) of $total runs succeeded"
[ $failed = 0 ]
