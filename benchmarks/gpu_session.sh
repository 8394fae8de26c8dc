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
# headroom: `shine branches --oracle` in corridor and crossflow, HEADROOM_EPISODES episodes
#   (default 4096, the size), one sampled decision per episode (the table is beside the
#   point here): the oracle planner against SHINE on the same episodes, in chunks of 256
#   episodes whose headroom so far is written after each (issue 37 item 3).
# finetune: `shine finetune` in crossflow (FT_EPISODES per round, default 256, 4 decisions
#   each), then `shine bench` of the fine-tuned and the shipped SHINE and Guidance-MPCC on
#   held-out seed 101 (EVAL_EPISODES, default 1024) (issue 37 items 4-5).
# replay: the replays (558 screened tracks) for LMPCC, Guidance-MPCC and SHINE, with the
#   success on the episodes whose recorded human kept clear of everyone (issue 36).
# attack: `shine attack --until-failures 50 --max-evaluations ATTACK_BUDGET` (default 4300): the
#   three arms (gradient, iid, cem) in rounds of 512 slots x 4 steps at equal budget, SHINE,
#   corridor, the objective ATTACK_OBJECTIVE (default brake), CEM with populations of 4 per
#   slot (one CEM iteration per round); attack.json rewritten after every round, so the
#   time limit leaves the last round's counts (issue 39 item 4). Sized to ~7 minutes on one
#   H100 (docs/attack.md, "Until N failures").
# tune: `shine tune` with the pathwise and the smoothed estimator, 4,096 held-out paired
#   episodes each (issue 39 items 2-3).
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
    replay)
      timeout "$limit" python -m benchmarks.worlds --out "$out/replay" --episodes 558 \
        --parallel 1 --worlds replay --planners lmpcc,gmpcc,shine > "$out/replay.log" 2>&1 & ;;
    attack)
      timeout "$limit" python -m shine_cli attack --planner shine --episodes 512 --steps 4 \
        --arms gradient,iid,cem --objective "${ATTACK_OBJECTIVE:-brake}" --until-failures 50 \
        --max-evaluations "${ATTACK_BUDGET:-4300}" --chunk 2560 \
        --set attack.cem.min_population=4 --set attack.cem.elite_fraction=0.25 \
        --out "$out/attack" > "$out/attack.log" 2>&1 & ;;
    tune)
      for est in pathwise smoothed; do
        timeout "$limit" python -m shine_cli tune --planner shine --episodes 256 --steps 50 \
          --eval-episodes 4096 --set tune.estimator=$est --out "$out/tune_$est" \
          > "$out/tune_$est.log" 2>&1 &
      done ;;
    headroom)
      for sc in corridor crossflow; do
        timeout "$limit" python -m shine_cli branches --scenario "$sc" --oracle \
          --episodes "${HEADROOM_EPISODES:-4096}" --set branches.decisions=1 \
          --out "$out/headroom/$sc" > "$out/headroom_$sc.log" 2>&1 &
      done ;;
    finetune)
      ft="$out/finetune" n=${EVAL_EPISODES:-1024}
      timeout "$limit" bash -c "python -m shine_cli finetune --scenario crossflow \
          --episodes ${FT_EPISODES:-256} --rounds 2 --steps 200 --set branches.decisions=4 \
          --out $ft && python -m shine_cli bench --scenario crossflow --seed 101 \
          --episodes $n --planners gmpcc,shine --out $ft/eval_shipped \
        && python -m shine_cli bench --scenario crossflow --seed 101 --episodes $n \
          --planners shine --weights $ft/shine_finetuned.msgpack --out $ft/eval_finetuned" \
        > "$out/finetune.log" 2>&1 & ;;
    profile) profile=1 ;;
    *) echo "gpu_session.sh: unknown part $part (worlds, inflated, branches, replay, headroom, finetune, attack, tune, profile)" >&2
       exit 2 ;;
  esac
done
wait
if [ "$profile" = 1 ]; then
  timeout "${PROFILE_LIMIT:-$limit}" python -m benchmarks.profile --out "$out/profile" \
    --batches 256,4096,16384 --repeats 3 > "$out/profile.log" 2>&1
fi
date -u >> "$out/gpu.txt"
