#!/usr/bin/env bash
# Several gpu_session.sh stages at once on one GPU:
#   bash benchmarks/gpu_parallel.sh STAGE...
# A stage written "EXTRA|STAGE" runs STAGE with TRAIN_EXTRA=EXTRA (train
# arguments appended, e.g. "--set policy_architecture=per_joint|vm20").
#
# Installs the wheels once, then starts every stage with its own OUT
# ($OUT/s1, $OUT/s2, ...) and an equal share of GPU memory
# (XLA_PYTHON_CLIENT_MEM_FRACTION, 0.9 split evenly). Every 15 s it copies each
# run's metrics.jsonl to $OUT/m, so that a call cut off by its time limit still
# returns the in-training evaluations. Prints the stages' logs at the end.
set -u
OUT=${OUT:-/tmp/out}
mkdir -p "$OUT/m"
bash benchmarks/gpu_session.sh >/dev/null 2>&1  # the install alone
frac=$(python3 -c "print(round(0.9 / $#, 3))")
copy_metrics() {
  for d in runs/*/; do cp "$d/metrics.jsonl" "$OUT/m/$(basename "$d").jsonl" 2>/dev/null; done
}
(while sleep 15; do copy_metrics; done) &
copier=$!
i=0
for spec in "$@"; do
  i=$((i + 1)) extra="" stage=$spec
  case $spec in *"|"*) extra=${spec%%|*} stage=${spec#*|} ;; esac
  OUT=$OUT/s$i XLA_PYTHON_CLIENT_MEM_FRACTION=$frac TRAIN_EXTRA="$extra" \
    bash benchmarks/gpu_session.sh "$stage" >/dev/null 2>&1 &
done
while [ "$(jobs -rp | wc -l)" -gt 1 ]; do wait -n; done  # all but the copier
kill "$copier"
copy_metrics
cat "$OUT"/s*/log | grep -v -e '^ *$' -e warp | tail -120
