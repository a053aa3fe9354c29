#!/usr/bin/env bash
# The 250 Hz realtime measurement of docs/vcan-runner.md, run inside the vcan VM. On the host, first:
#   NUMBA_CPU_NAME=generic NUMBA_CACHE_DIR=$PWD/runs/numba-cache .venv/bin/python -m hil.vcan.numba_cache
#   .venv/bin/hil design --law none --period 0.004 --set command_latency_s=0.004 --save runs/none-250hz.npz
# then: .venv/bin/hil vcan run -- bash tools/vcan_250hz.sh
set -u
cd "$(dirname "$0")/.."
export NUMBA_CPU_NAME=generic NUMBA_CACHE_DIR="$PWD/runs/numba-cache"
out=runs/vm250
rm -rf "$out" && mkdir -p "$out"
.venv/bin/plant-emulator -i socketcan -c vcan0 --period 0.004 --substep 0.001 --forever --failsafe-ticks 15 \
    --run-dir "$out" --summary-json "$out/plant-summary.json" --rerun none > "$out/emu.log" 2>&1 &
emulator=$!
.venv/bin/hil controller -i socketcan -c vcan0 --period 0.004 --law none --scenario paper \
    --set command_latency_s=0.004 --design runs/none-250hz.npz --duration 6 \
    --reference step:amplitude_rad=0.05,start_s=2.0 --spin-us 0 --startup-timeout 200 --failed-after 50 \
    --implausible-after 25 --run-dir "$out" --summary-json "$out/controller-summary.json" --rerun none \
    > "$out/ctrl.log" 2>&1
kill -TERM "$emulator"
wait "$emulator"
tail -n 25 "$out/ctrl.log"
tail -n 12 "$out/emu.log"
