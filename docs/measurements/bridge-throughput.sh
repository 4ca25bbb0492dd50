#!/usr/bin/env bash
# The Zenoh bridge's throughput (docs/BRIDGE.md#measured): N robots on
# host A (an iceoryx2 prefix), each a simulator and a filter on the
# shipped weights at RATE_HZ, all through ONE bridge to host B (another
# prefix) over TCP on 127.0.0.1; `deeptrack topic hz occupancy` on host B
# reads every robot for SECONDS. Also prints the bridges' CPU time
# (user+system) over the run.
# Usage: docs/measurements/bridge-throughput.sh ROBOTS RATE_HZ SECONDS   (release build first)
set -euo pipefail
robots=$1 rate=$2 seconds=$3
bin=target/release
port=$((20000 + RANDOM % 20000))
pa=(--iox2-prefix dtz_thrA_) pb=(--iox2-prefix dtz_thrB_)
pids=()
trap 'kill "${pids[@]}" 2>/dev/null; wait 2>/dev/null; rm -f /dev/shm/dtz_thr*' EXIT
names=()
for i in $(seq 1 "$robots"); do names+=(--robot "r$i=r$i"); done
for i in $(seq 1 "$robots"); do
    $bin/filter_process --instance "r$i" "${pa[@]}" --status-interval 3600 2>/dev/null & pids+=($!)
done
$bin/deeptrack-bridge "${pb[@]}" "${names[@]}" --in occupancy --listen tcp/127.0.0.1:$port --status-interval 0 2>/dev/null & pids+=($!)
bridge_b=$!
$bin/deeptrack-bridge "${pa[@]}" "${names[@]}" --out occupancy --connect tcp/127.0.0.1:$port --status-interval 0 2>/dev/null & pids+=($!)
bridge_a=$!
sleep 3 # the processes start; the readers below wait for answers themselves
for i in $(seq 1 "$robots"); do
    $bin/sim_process --instance "r$i" "${pa[@]}" --rate-hz "$rate" --seed "$i" --status-interval 3600 2>/dev/null & pids+=($!)
done
cpu() { awk '{print $14 + $15}' "/proc/$1/stat"; }
a0=$(cpu $bridge_a) b0=$(cpu $bridge_b)
readers=()
for i in $(seq 1 "$robots"); do
    $bin/deeptrack topic hz occupancy --instance "r$i" "${pb[@]}" --seconds "$seconds" | sed "s/^/robot r$i on host B: /" &
    readers+=($!)
done
wait "${readers[@]}"
tick=$(getconf CLK_TCK)
echo "bridge A (out) CPU: $(( ($(cpu $bridge_a) - a0) * 1000 / tick )) ms, bridge B (in) CPU: $(( ($(cpu $bridge_b) - b0) * 1000 / tick )) ms, over about ${seconds} s"
