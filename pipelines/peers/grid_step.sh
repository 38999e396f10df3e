#!/usr/bin/env bash
# The hash-grid training step of msnerf beside a peer's step of the same shape, in one run:
#   pipelines/peers/grid_step.sh PYTHON PEER_SCRIPT [SAMPLES ...]
# PEER_SCRIPT is a PyTorch (or other) step that takes --samples --threads --warmup --steps
# --log2-table --n-max and prints `ms_step_median=… samples_per_s=…` (the instant-NGP field:
# 16 levels × 2 features, 2^19 entries a level, resolutions 16…2048, density MLP 32→64→16,
# colour MLP on 15 + 16 SH → 64 → 64 → 3, MSE, backward, Adam). msnerf's side is `bench` on
# the `grid` preset with the peer's table and resolutions, method `grid`: its step also
# samples the rays, composites both passes and runs Adam, so the comparison is
# conservative for msnerf. Both run on RAYON_NUM_THREADS (default 2) threads, in turns
# (msnerf, peer, msnerf, peer) for each sample count; prints one line per run and the
# ratio of the medians. Needs a release build (make build).
set -euo pipefail
py=${1:?usage: grid_step.sh PYTHON PEER_SCRIPT [SAMPLES ...]}
peer=${2:?usage: grid_step.sh PYTHON PEER_SCRIPT [SAMPLES ...]}
shift 2
[ $# -gt 0 ] && samples=("$@") || samples=(65536 262144)
threads=${RAYON_NUM_THREADS:-2}
tmp=$(mktemp -d)
trap 'rm -rf "$tmp"' EXIT
sed -e 's/^log2_table = .*/log2_table = 19/' -e 's/^max_res = .*/max_res = 2048/' \
  pipelines/presets/grid.toml > "$tmp/grid_peer.toml"
ours() {
  RAYON_NUM_THREADS=$threads target/release/bench --archs "$tmp/grid_peer.toml" --methods grid \
    --samples "$1" --steps 3 --shards 1 --out "$tmp/bench.json" > "$tmp/bench.log" 2>&1
  "$py" - "$tmp/bench.json" <<'PY'
import json, sys
r = json.load(open(sys.argv[1]))["rows"][0]
print(f"{r['train_samples_per_s']:.0f}")
PY
}
theirs() {
  "$py" "$peer" --samples "$1" --threads "$threads" --warmup 2 --steps 5 --log2-table 19 \
    --n-max 2048 | sed -n 's/.*samples_per_s=\([0-9]*\).*/\1/p'
}
printf '%-9s %-7s %12s\n' samples who samples/s
for n in "${samples[@]}"; do
  a1=$(ours "$n"); b1=$(theirs "$n"); a2=$(ours "$n"); b2=$(theirs "$n")
  printf '%-9s %-7s %12s\n' "$n" msnerf "$a1" "$n" peer "$b1" "$n" msnerf "$a2" "$n" peer "$b2"
  "$py" -c "import statistics as s; a=s.median([$a1,$a2]); b=s.median([$b1,$b2]); print(f'$n samples: msnerf {a:.0f}/s, peer {b:.0f}/s, msnerf/peer {a/b:.2f}x')"
done
