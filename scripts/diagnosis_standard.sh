#!/bin/bash
# The real-data DEM diagnosis and its blind validation at one fidelity, on two cores, resumable.
#
#     scripts/diagnosis_standard.sh [WORK_DIR] [FIDELITY]   (defaults: runs/diag_real_std standard;
#                                                            dibble on the PATH, e.g. .venv/bin)
#
# FIDELITY: standard or paper (the real data press 5-15 mm; quick presses at most 5 mm).
# Every press is kept in WORK_DIR/real_runs/results (one JSON per press, written atomically);
# start it again after a stop and it simulates only what is missing.  Stored presses of an
# earlier hole measurement are carried over first (dibble diagnose remeasure).  Steps:
#   1. two diagnoses side by side, each on its own share of the candidates (one core each);
#   2. the twins of every candidate and of none (strength 1, 0.1 mm noise, seed 1);
#   3. the diagnosis with every candidate and the validation, both from the stored presses.
# Results: WORK_DIR/real.json (+ .h5, PNGs) and WORK_DIR/v/real.json; logs in WORK_DIR/*.log.
set -u
WORK=$(realpath -m "${1:-runs/diag_real_std}")
FID=${2:-standard}
COMMON=(--params xia2025 --fidelity "$FID" --simulator dem --pool-speeds 6 --threads 1)
export DIBBLE_CACHE_DIR=${DIBBLE_CACHE_DIR:-$WORK/cache}
mkdir -p "$WORK/real_runs/results" "$WORK/A" "$WORK/B" "$WORK/v"
for d in A B v; do ln -sfn ../real_runs "$WORK/$d/real_runs"; done
EFFECTS_ALL=(none material_stiffness wall_friction rolling_model elastoplastic_adhesion bonded_particles particle_shape)
for e in "${EFFECTS_ALL[@]}"; do ln -sfn ../real_runs "$WORK/v/twin_${e}_runs"; done

dibble diagnose remeasure --store "$WORK/real_runs/results" 2>/dev/null

diag() {   # diag OUT EFFECTS
  dibble diagnose --measured reference "${COMMON[@]}" --effects "$2" --heldout-from grid --out "$1" --json
}
diag "$WORK/A/real.h5" material_stiffness,bonded_particles,wall_friction > "$WORK/A.log" 2>&1 &
a=$!
{
  diag "$WORK/B/real.h5" rolling_model,elastoplastic_adhesion,particle_shape
  for e in "${EFFECTS_ALL[@]}"; do
    dibble diagnose twin --effect "$e" --strength 1 --noise-mm 0.1 --seed 1 "${COMMON[@]}" \
      --out "$WORK/v/twin_$e.csv" || echo "twin $e: no twin (see above)"
  done
} > "$WORK/B.log" 2>&1
wait $a
diag "$WORK/real.h5" "$(IFS=,; echo "${EFFECTS_ALL[*]:1}")" > "$WORK/real.log" 2>&1
dibble diagnose validate --strengths 1 --noise-mm 0.1 --seeds 1 "${COMMON[@]}" --heldout-from grid \
  --out "$WORK/v/real.json" > "$WORK/validate.log" 2>&1
tail -n 12 "$WORK/validate.log"
