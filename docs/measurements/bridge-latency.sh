#!/usr/bin/env bash
# The Zenoh bridge's added latency (docs/BRIDGE.md#measured): host A (an
# iceoryx2 prefix) runs the simulator and the filter on the shipped
# weights; its bridge sends the answers to host B (another prefix) over
# TCP on 127.0.0.1. `deeptrack topic hz occupancy` on both hosts at once
# measures each answer's age (receipt - scan stamp, CLOCK_MONOTONIC): the
# local path on A, the bridged path on B, for the same answers.
# Usage: docs/measurements/bridge-latency.sh RATE_HZ SECONDS   (release build first)
set -euo pipefail
rate=$1 seconds=$2
bin=target/release
port=$((20000 + RANDOM % 20000))
a=(--instance lat --iox2-prefix dtz_latA_) b=(--instance lat --iox2-prefix dtz_latB_)
pids=()
trap 'kill "${pids[@]}" 2>/dev/null; wait 2>/dev/null; rm -f /dev/shm/dtz_lat*' EXIT
$bin/filter_process "${a[@]}" --status-interval 3600 2>/dev/null & pids+=($!)
$bin/deeptrack-bridge "${b[@]}" --robot lat --in occupancy --listen tcp/127.0.0.1:$port --status-interval 0 2>/dev/null & pids+=($!)
$bin/deeptrack-bridge "${a[@]}" --robot lat --out occupancy --connect tcp/127.0.0.1:$port --status-interval 0 2>/dev/null & pids+=($!)
sleep 3 # the processes start; the measurement below waits for answers itself
$bin/sim_process "${a[@]}" --rate-hz "$rate" --status-interval 3600 2>/dev/null & pids+=($!)
$bin/deeptrack topic hz occupancy "${a[@]}" --seconds "$seconds" | sed "s/^/local  (host A) ${rate} Hz: /" &
local=$!
$bin/deeptrack topic hz occupancy "${b[@]}" --seconds "$seconds" | sed "s/^/bridged (host B) ${rate} Hz: /"
wait $local
