#!/usr/bin/env bash
# Every GPU measurement of the 2026-12-24 session in one script; the parts named run at the
# same time on the card (profile: alone, after the others, since it times kernels):
#
#     bash benchmarks/gpu_session.sh worlds,branches DIR
#     bash benchmarks/gpu_session.sh profile DIR
#
# worlds: `python -m benchmarks.worlds`, the shipped configuration, 1,024 episodes per world
#   and planner (replays: the 558 that pass the screen), all five planners (issue 36).
# inflated: the same worlds for LMPCC, Guidance-MPCC and SHINE with the inflation by the
#   filter's uncertainty (planner.inflation_confidence=0.95), 512 episodes (issue 36 item 2).
# branches: `shine branches` in corridor, crossflow and crossing, 256 episodes x 12 decisions
#   x 4 classes each (issue 37).
# profile: `python -m benchmarks.profile` at 256 / 4,096 / 16,384 (issue 40).
# Each part has its own time limit (LIMIT s, default 520) so that a slow one leaves the
# others' files; DIR gets one folder and one log per part and gpu.txt (card, jax, commit,
# start and end times).
set -u
parts=${1:?usage: gpu_session.sh PART[,PART...] DIR}
out=${2:?usage: gpu_session.sh PART[,PART...] DIR}
limit=${LIMIT:-520}
mkdir -p "$out"
{ nvidia-smi --query-gpu=name,memory.total --format=csv,noheader 2>/dev/null
  python -c "import jax; print(jax.__version__, jax.devices())"
  git log -1 --format=%H 2>/dev/null; date -u; } > "$out/gpu.txt" 2>&1
export XLA_PYTHON_CLIENT_PREALLOCATE=false
profile=0
for part in ${parts//,/ }; do
  case "$part" in
    worlds)
      timeout "$limit" python -m benchmarks.worlds --out "$out/worlds" --episodes 1024 \
        --parallel 5 --planners social_force,drl,lmpcc,gmpcc,shine > "$out/worlds.log" 2>&1 & ;;
    inflated)
      timeout "$limit" python -m benchmarks.worlds --out "$out/inflated" --episodes 512 \
        --parallel 4 --worlds corridor,circle_crossing,groups,replay \
        --planners lmpcc,gmpcc,shine --set planner.inflation_confidence=0.95 \
        > "$out/inflated.log" 2>&1 & ;;
    branches)
      for sc in corridor crossflow crossing; do
        timeout "$limit" python -m shine_cli branches --scenario "$sc" --episodes 256 \
          --out "$out/branches/$sc" > "$out/branches_$sc.log" 2>&1 &
      done ;;
    profile) profile=1 ;;
    *) echo "gpu_session.sh: unknown part $part (worlds, inflated, branches, profile)" >&2
       exit 2 ;;
  esac
done
wait
if [ "$profile" = 1 ]; then
  timeout "$limit" python -m benchmarks.profile --out "$out/profile" \
    --batches 256,4096,16384 --repeats 3 > "$out/profile.log" 2>&1
fi
date -u >> "$out/gpu.txt"
