#!/usr/bin/env bash
# The fleet trainer's speed (docs/BRIDGE.md#measured): one trainer_process
# --source live on the default grid and recipe, learning from ROBOTS
# simulated robots (each its own instance, scans at 10 Hz) for SECONDS;
# prints the trainer's final line (iterations, it/s, per-robot windows).
# Usage: docs/measurements/fleet-trainer.sh ROBOTS SECONDS   (release build first)
set -euo pipefail
robots=$1 seconds=$2
bin=target/release
p=(--iox2-prefix dtz_fleet_)
pids=()
trap 'kill "${pids[@]}" 2>/dev/null; wait 2>/dev/null; rm -f /dev/shm/dtz_fleet_*' EXIT
names=$(seq -s, -f "r%g" 1 "$robots")
for i in $(seq 1 "$robots"); do
    $bin/sim_process --instance "r$i" "${p[@]}" --rate-hz 10 --seed "$i" --status-interval 3600 2>/dev/null & pids+=($!)
done
timeout -s INT "$seconds" $bin/trainer_process --instance fleet "${p[@]}" --source live --live-instance "$names" \
    --iterations 0 --status-interval 3600 2>&1 | grep "done iteration"
