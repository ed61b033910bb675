#!/usr/bin/env bash
# The RD figures doc/rd-kitti.png and doc/rd-ouster.png: pct-eval measures PCT's modes on a few
# sweeps (writing doc/rd/*.csv), then examples/plots.rs draws them with the peers' published
# KITTI points (doc/rd/peers-kitti.csv). The Ouster figure has no peer points: none are published
# for those sweeps. Runs at the lowest priority; about 10 minutes on 2 busy cores.
#
#   bash doc/rd/figures.sh            (data from ../shared/data, or $PCT_SHARED_DATA)
set -euo pipefail
cd "$(dirname "$0")/../.."
DATA="${PCT_SHARED_DATA:-../shared/data}"
TARGET="${CARGO_TARGET_DIR:-target}"
cargo build --release -p pct --bin pct-eval --example plots
EVAL=(nice -n 19 "$TARGET/release/pct-eval")
PLOTS=(nice -n 19 "$TARGET/release/examples/plots")

# Two sweeps of each KITTI val drive; one Ouster sweep of each model (OS0, OS1, OS2) and beam count.
KITTI=("$DATA"/kitti/val/driveD_0000000048.bin "$DATA"/kitti/val/driveD_0000000051.bin
  "$DATA"/kitti/val/driveG_000000.bin "$DATA"/kitti/val/driveG_000003.bin)
OUSTER=("$DATA"/ouster/OS-0-32-U1_v2.2.0_1024x10_f0.bin "$DATA"/ouster/OS-1-128_v2.3.0_1024x10_lb_n3_f0.bin
  "$DATA"/ouster/OS-2-128-U1_v2.3.0_1024x10_f0.bin "$DATA"/ouster/OS-1-32-G_v2.1.1_1024x10_f0.bin)

STEPS=0.002,0.005,0.01,0.02,0.05,0.1,0.2,0.4
MERGED_STEPS=0.05,0.1,0.2,0.3,0.4,0.5
LEARNED_STEPS=0.15,0.2,0.3,0.4

for set in kitti ouster; do
  if [ "$set" = kitti ]; then files=("${KITTI[@]}"); else files=("${OUSTER[@]}"); fi
  out=doc/rd/$set
  "${EVAL[@]}" "${files[@]}" --json --precision "$STEPS" --csv "$out-default.csv" --force >/dev/null
  "${EVAL[@]}" "${files[@]}" --json --precision "$STEPS" --no-scan --csv "$out-grid.csv" --force >/dev/null
  "${EVAL[@]}" "${files[@]}" --json --precision "$MERGED_STEPS" --merge-duplicates --csv "$out-merged.csv" --force >/dev/null
  "${EVAL[@]}" "${files[@]}" --json --precision "$LEARNED_STEPS" --code-len 9 --csv "$out-learned.csv" --force >/dev/null
done

# One line per mode: LABEL=CSV.
series() {
  printf '%s\n' \
    "PCT default (scan order where smaller)=doc/rd/$1-default.csv" \
    "PCT grid, scan order off (--no-scan)=doc/rd/$1-grid.csv" \
    "PCT merged duplicates (--merge-duplicates)=doc/rd/$1-merged.csv" \
    "PCT learned l=9 offered (--code-len 9)=doc/rd/$1-learned.csv"
}
mapfile -t kitti < <(series kitti)
mapfile -t ouster < <(series ouster)
"${PLOTS[@]}" rd doc/rd-kitti.png "KITTI val, 4 sweeps (peers: their published KITTI points)" \
  --peers doc/rd/peers-kitti.csv "${kitti[@]}"
"${PLOTS[@]}" rd doc/rd-ouster.png "Ouster, 4 sweeps (no published peer points)" "${ouster[@]}"
