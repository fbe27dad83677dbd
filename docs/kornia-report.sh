#!/usr/bin/env bash
# docs/experiments/2026-12-16-kornia-sift-proxy-vs-direct.md: SumLog-E trained for
# kornia-sift with the proxy and directly, evaluated with kornia-sift, OpenCV SIFT and
# viso2 against Gray on the first 50 frames of synth route2 at offset +1. About 50 min on
# 2 CPU cores. Tables: python -m bench table $OUT/runs/synth-<matcher>-*
set -euo pipefail
cd "$(dirname "$0")/.."
PY=${PY:-.venv/bin/python}
OUT=${OUT:-results/kornia-report}
mkdir -p $OUT
DIRECT_PAIRS=${DIRECT_PAIRS:-48}
DIRECT_EPOCHS=${DIRECT_EPOCHS:-1}
stamp() { date +%s; }
log() { echo "[$(date +%H:%M:%S)] $*" | tee -a $OUT/times.txt; }

log "surrogate grid on the training split's validation pairs"
$PY -m bench train --matcher kornia-sift --transform sumlog-e --objective direct \
    --surrogate-grid temperature=0.005,0.01,0.02,0.05 > $OUT/grid.txt 2>&1
TEMP=$(grep -o "temperature=[0-9.e-]*" $OUT/grid.txt | tail -1 | cut -d= -f2)
log "chosen temperature $TEMP"

t0=$(stamp)
$PY -m bench train --matcher kornia-sift --transform sumlog-e --max-pairs 96 --epochs 2 --max-fidelity-pairs 48 > $OUT/train_proxy.txt 2>&1
log "proxy training (96 pairs, 2 epochs): $(( $(stamp) - t0 )) s"
PROXY=$(grep "best checkpoint:" $OUT/train_proxy.txt | tail -1 | awk '{print $3}')

t0=$(stamp)
$PY -m bench train --matcher kornia-sift --transform sumlog-e --objective direct --surrogate-opt temperature=$TEMP \
    --max-pairs $DIRECT_PAIRS --epochs $DIRECT_EPOCHS --batch-size 4 --max-fidelity-pairs 48 --device cpu > $OUT/train_direct.txt 2>&1
log "direct training ($DIRECT_PAIRS pairs, $DIRECT_EPOCHS epochs, batch 4): $(( $(stamp) - t0 )) s"
DIRECT=$(grep "best checkpoint:" $OUT/train_direct.txt | tail -1 | awk '{print $3}')
echo "$PROXY" > $OUT/proxy_ckpt; echo "$DIRECT" > $OUT/direct_ckpt

run() { local name=$1; shift; t0=$(stamp); $PY -m bench run "$@" --set frames=50 --out $OUT/runs --quiet > $OUT/run_$name.txt 2>&1; log "run $name: $(( $(stamp) - t0 )) s"; }
run ks-gray --matcher kornia-sift --transform gray
run ks-proxy --matcher kornia-sift --transform sumlog-e --weights $PROXY
run ks-direct --matcher kornia-sift --transform sumlog-e --weights $DIRECT
for m in sift viso2; do
  run $m-gray --matcher $m --transform gray
  run $m-proxy --matcher $m --transform sumlog-e --weights $PROXY
  run $m-direct --matcher $m --transform sumlog-e --weights $DIRECT
done
log done
