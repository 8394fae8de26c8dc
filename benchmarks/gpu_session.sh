#!/usr/bin/env bash
# Every GPU measurement of the 2026-12-24 session in one script; the parts named run at the
# same time on the card (profile: alone, after the others, since it times kernels). Measured on
# one H200 (2026-12-24): tune, attack and tune_window do not fit one 600 s call when they share
# the card (none finished; docs/differentiable.md, "Sizes of the GPU tune"): give each its own
# call. Alone on one H200 (2026-12-24): `inflated,steprows` took 484 s (the four worlds side by
# side 277-339 s), `headroom` at HEADROOM_EPISODES=1024 ORACLE_CHUNK=512 one family per call
# 465-520 s. What is left, one call each: finetune (issue 37: the headroom is 2-3 points),
# tune, attack, headroom at 4,096 (four calls per family), profile's step at 16,384. The
# evening session of 2026-12-24 got no machine (ten failed starts, H100 and H200, 1,276 s of
# its budget). The night session (one H100, 2026-12-24): `finetune` with FT_EPISODES=128
# EVAL_EPISODES=2048 LIMIT=540 ran its baselines (the two bench commands, about 4 minutes in
# all) but the fine-tune was still compiling at 540 s (XLA: a very slow compile of a multiply
# fusion; its log now names each phase with elapsed seconds): give the fine-tune a call of its
# own first (`finetune` with EVAL_EPISODES small, or `shine finetune` alone, LIMIT=580), then
# `finetune_eval` with FT_DIR carried in. `wires` (issue 40) took 497 s in its older form.
# The late-night session (one H100, 22:38-23:02 UTC): `algebra` 515 s (its `shine bench` row
# and the unroll-30 row did not finish: the bench's chunk was 50 then), `algebra_loop` 456 s,
# then `benchmarks.mpc` in either algebra (82 s); two more starts failed (one "no machine",
# one taken back mid-run), 336 s of the budget; `mpc_step`'s profile at 4,096 alone ran in a last
# 75 s call (the two recursions are about 0.3 ms each per Gauss-Newton step: docs/performance.md).
# The session of 2026-12-25 (one H100, 00:56-01:40 UTC, five calls, no failed start):
# `bench4096` (369 s; the five planners' batches 322 s compile included), `kernels` three times
# (409 / 343 / 310 s; the batch-first kernels of the third call are not shipped), then `shine
# bench --episodes 4096 --planners lmpcc,shine --set run.stage_algebra=kernel` alone (142 s).
# The session of 2026-12-25 03:27 UTC: `attack` alone on one H100 (179 s: one round, its budget
# stops a second; docs/attack.md), `ab_worlds` with planner.v_max=2.0 (282 s on one H100; its
# per-world folders did not come back: more files than a call returns, so write them as one
# tarball), two failed H100 starts, then on one H200 `ab_worlds` with three arms (1.5 / 2.0 /
# 1.75 m/s, 414 s) and on held-out episodes (AB_SEED=1, 512 episodes, 240 s).
# The session of 2026-12-25 06:15 UTC: `ab_worlds` with AB_ARMS="c:planner.v_max=1.75"
# AB_PLANNERS=shine AB_EPISODES=2048 AB_SEED=2 on one H200 (314 s), `tune` in the circle
# crossing alone on one H100 (381 s), then five failed starts (H100 and H200, about 90 s each).
# The session of 2026-12-25 09:01 UTC: three failed starts, then `finetune` with FT_ONLY=1 and
# FT_IMITATION (the imitation file built on the CPU) alone on one H200 (476 s: 2 rounds of 256
# episodes, 457 s; no slow compile), then `ab_worlds,finetune_eval` on one H100 (438 s). That
# call's tarball did not come back: with eight logs copied beside it, $OUT held more
# files than a call returns, so copy only the tarball (and at most a log or two) into $OUT.
# The session of 2026-12-25 12:07 UTC: `ab_worlds,finetune_eval` (circle crossing arms at
# seed 4, the fine-tune in the corridor) on one H100 (357 s), two failed starts, the same with
# the filter arms at seed 5 and the crossing on one H200 (341 s), then `ab_worlds` of the
# smoother filter in four worlds at seed 6 on one H100 (198 s; it shipped).
# The session of 2026-12-25 14:33 UTC: ten failed starts (H100 and H200, about 90-180 s each),
# then one call on one H100 (444 s): `ab_worlds,dedup` with AB_PLANNERS=lmpcc,gmpcc AB_SEED=6
# AB_ARMS="f10:planner.kalman.acceleration_std=1.0" LIMIT=380 DEDUP_LIMIT=150 (the worlds about
# 290 s; dedup finished only the step and the guidance at 256 in its 150 s).
# Next, one call each: `dedup,branch_rate` with DEDUP_GUIDANCE_ONLY=1
# DEDUP_BATCHES=4096,16384 BRANCH_RATE_SCENARIOS=crossflow BRANCH_RATE_EPISODES=512 (about 300 s;
# the guidance row with the packed keys, the branch rate after its compile); the maneuver gate
# in four worlds (`ab_worlds` with AB_PLANNERS=shine AB_SEED=7
# AB_ARMS="gate:planner.kalman.maneuver_acceleration_std=2.0"); `LOOP_ALGEBRAS="kernel scalar"`
# algebra_loop; `mpc_step` with `--against run.stage_algebra=kernel`; the headroom at 4,096
# (four calls per family); finetune_eval with FT_EVAL_SCENARIO="circle_crossing groups".
#
#     bash benchmarks/gpu_session.sh worlds,branches DIR
#     bash benchmarks/gpu_session.sh profile DIR
#
# worlds: `python -m benchmarks.worlds`, the shipped configuration, 1,024 episodes per world
#   and planner (replays: the 558 that pass the screen), all five planners (issue 36).
# inflated: the same worlds for LMPCC, Guidance-MPCC and SHINE with the inflation by the
#   filter's uncertainty (planner.inflation_confidence=0.95), INFLATED_EPISODES episodes
#   (default 1024: the worlds part's size, so each row pairs with its row; issue 36 item 2).
# branches: `shine branches` in corridor, crossflow and crossing, 256 episodes x 12 decisions
#   x 4 classes each (issue 37).
# branch_rate: `shine branches` alone on the card, one family after the other
#   (BRANCH_RATE_SCENARIOS, default "crossflow corridor"), BRANCH_RATE_EPISODES episodes
#   (default 1024) x BRANCH_RATE_DECISIONS decisions (default 4) x 4 classes: the branch
#   program's rate after its compile (branches.json run.timing: every slot and the valid
#   ones) and a family's table wall time against the 100,000 per minute and 5 minutes
#   (issue 37; BRANCH_RATE_LIMIT per family, default 240).
# dedup: `python -m benchmarks.dedup` alone on the card: the shipped step and the guidance
#   plan at batch 256 / 4,096 / 16,384 with the packed-key class deduplication against the
#   pairwise test it replaced, interleaved, outputs compared (issue 40; DEDUP_LIMIT, default 150;
#   DEDUP_BATCHES the guidance's batches; DEDUP_GUIDANCE_ONLY=1 skips the step). Measured on one
#   H100 (2026-12-25 15:45 UTC): in 150 s only the step and the guidance at 256 finished.
# headroom: `shine branches --oracle` in HEADROOM_SCENARIOS (default "corridor crossflow"),
#   HEADROOM_EPISODES episodes
#   (default 4096, the size), one sampled decision per episode (the table is beside the
#   point here): the oracle planner against SHINE on the same episodes, in chunks of
#   ORACLE_CHUNK (default 256) episodes whose headroom so far is written after each (issue 37
#   item 3).
# finetune: `shine finetune` in crossflow (FT_EPISODES per round, default 256, 4 decisions
#   each, FT_ROUNDS rounds, default 2), then `shine bench` of the fine-tuned SHINE on held-out
#   seed 101 (EVAL_EPISODES, default 4096, the size, in chunks of EVAL_CHUNK, default
#   2048) in FT_EVAL_SCENARIO (default crossflow); beside it on the card, the same episodes
#   for Guidance-MPCC and the shipped SHINE, then Guidance-MPCC with the H = 0 rule as its
#   selector (planner.heuristic=H0_rule) (issue 37 items 4-5). `python -m
#   benchmarks.finetune_eval DIR/finetune` pairs them. FT_ONLY=1: the fine-tune alone (no
#   evaluation, no baselines); FT_IMITATION=FILE: the imitation term's problems and candidates
#   from FILE (`shine finetune --imitation`; build it on a CPU: every `shine finetune` writes
#   DIR/imitation.npz); the weights are written after every round, so a time limit leaves the
#   last finished one (finetune.json: "finished": false).
# finetune_eval: the same three evaluations of FT_DIR's shine_finetuned.msgpack (default
#   DIR/finetune, e.g. an earlier call's, carried in) in each of FT_EVAL_SCENARIO (one
#   scenario or several, space-separated, side by side on the card), into
#   DIR/finetune_SCENARIO/.
# replay: the replays (558 screened tracks) for LMPCC, Guidance-MPCC and SHINE, with the
#   success on the episodes whose recorded human kept clear of everyone (issue 36).
# attack: `shine attack --until-failures 50 --max-evaluations ATTACK_BUDGET` (default 4300): the
#   three arms (gradient, iid, cem) in rounds of 512 slots x 4 steps at equal budget, SHINE,
#   corridor, the objective ATTACK_OBJECTIVE (default brake), CEM with populations of 4 per
#   slot (one CEM iteration per round); attack.json rewritten after every round, so the
#   time limit leaves the last round's counts (issue 39 item 4). Sized to ~7 minutes on one
#   H100 (docs/attack.md, "Until N failures").
# tune: `shine tune` of TUNE_PARAMS (default what decides outcomes: mpc.weights, consistency,
#   pedestrian_margin, v_max) in TUNE_SCENARIO (default corridor) on the success-time Pareto
#   objective over whole episodes (diff.objective=pareto, diff.steps=TUNE_DIFF_STEPS, default
#   0: env.timeout_steps; diff.window=TUNE_WINDOW, default 0), one run per TUNE_ESTIMATORS
#   entry (default "pathwise smoothed", side by side): the pathwise estimator with the
#   (1+1)-ES at equal cost, and the smoothed one (2 pairs a step, no ES), lambda =
#   TUNE_TIME_WEIGHT (default 0.005 per second: the CPU run of 2026-12-24 found 0.05 trades
#   safety for speed); TUNE_EPISODES (default 64) training episodes per step, TUNE_STEPS
#   (default 4; smoothed: one fewer) Adam steps, TUNE_EVAL (default 4,096) held-out paired
#   episodes each in one batch (issue 39 item 3); TUNE_CMA=true adds CMA-ES to the pathwise
#   run (needs the `cma` wheel in .whl/). Sized for about 7 minutes each sharing one
#   card: see docs/differentiable.md, "Sizes of the GPU tune". Measured alone on one H100
#   (2026-12-25): circle crossing, v_max and pedestrian_margin, 10 steps of 128 episodes of
#   200 periods, 4,096 held-out: 363 s.
# tune_window: `python -m benchmarks.tune_window`, the whole-episode gradient at windows 0, 50
#   and 100 against the smoothed one on 8 episodes (issue 39 item 3: which window the tune
#   needs), beside the tune runs.
# profile: `python -m benchmarks.profile` at 256 / 4,096 / 16,384 (issue 40).
# steprows: what the profile of 2026-12-24 left (issue 40), alone on the card after the other
#   parts: the closed-loop step of SHINE and LMPCC at 4,096 and 16,384
#   (`benchmarks.profile --parts step`, STEP_LIMIT s, default 200), then `python -m
#   benchmarks.mpc --problems 50 --quality 50` (the batch schedules `shine bench` runs on the
#   backend; MPC_LIMIT s, default 150).
# wires: the straight-wire guidance (planner.straight_wires, issue 40) against the per-step
#   tests it replaced, alone on the card after the other parts: the guidance plan at 256 /
#   4,096 / 16,384, then SHINE's closed-loop period at the same batches, each row followed by its per-step
#   twin in one table (`benchmarks.profile --against planner.straight_wires=false`;
#   WIRES_LIMIT s, default 400). Measured on one H100 (2026-12-24, the earlier form of this
#   part: two runs of 140 s): the straight rows take about 100 s, the per-step guidance's
#   compile at 4,096 and 16,384 more than 110 s each.
# algebra: the MPC's stage recursions in the scalar algebra (run.stage_algebra=scalar,
#   issue 40 Change 2) against the matrix one, alone on the card after the other parts: the
#   fixed-schedule solve at 4,096 and 16,384 with stage unroll 5 (what `shine bench` runs on
#   a GPU) and 1 (ALGEBRA_MPC_LIMIT s each, default 110), one closed-loop period of SHINE and
#   LMPCC at 4,096 (ALGEBRA_STEP_LIMIT, 170), each row followed by its scalar twin
#   (`benchmarks.profile --against`); then `shine bench --episodes 4096 --planners
#   lmpcc,shine` of what ships (episodes per minute; ALGEBRA_BENCH_LIMIT, 150) and the scalar
#   solve fully unrolled (stage unroll 30) at 16,384 (ALGEBRA_UNROLL_LIMIT, 60).
# algebra_loop: the closed loop in either algebra, alone on the card: `python -m
#   benchmarks.closed_loop --planners shine,lmpcc --episodes 4096` (one batch each, the shipped
#   tree) with run.stage_algebra=scalar, then =matrix (LOOP_ALGEBRAS, default "scalar matrix";
#   LOOP_LIMIT s each, default 260):
#   episodes per minute and the same seeded episodes' outcomes (episodes.csv) to pair. Measured
#   on one H100 (2026-12-24, `algebra`): the `shine bench` row of that part did not finish in
#   150 s (its default chunk was 50 episodes; a GPU's is 4,096 since), so the closed loop is
#   timed here instead.
# mpc_step: where one Gauss-Newton step of the solve a GPU runs (stage unroll 5, scalar
#   algebra) spends its time: `benchmarks.profile --parts mpc_step,mpc` at 4,096 and 16,384,
#   the step's cumulative pieces at 16,384 (benchmarks.mpc_pieces: rollout, jac, stage,
#   riccati, forward, merit) and the whole solve, each row beside the matrix algebra's
#   (MPC_STEP_LIMIT s, default 200; issue 40: what the next change should target).
# kernels: the MPC's stage recursions as one kernel each (run.stage_algebra=kernel,
#   mpc.stage_kernels; issue 40 Change 3) against the scalar algebra a GPU runs now, alone on
#   the card: `python -m benchmarks.stage_kernels` (each recursion alone at 4,096 and 16,384,
#   KERNELS_CHECK_BATCHES; the kernel variants KERNEL_VARIANTS, default "128,64"; and the
#   difference from the scalar one; KERNELS_CHECK_LIMIT s, default 80), the solve at 4,096
#   (`benchmarks.profile --parts mpc`; KERNELS_MPC_LIMIT, 80), one closed-loop period of LMPCC
#   and SHINE at 4,096 (`--parts step`; KERNELS_STEP_LIMIT, 220), each row beside its twin,
#   then `python -m benchmarks.mpc --problems 50 --quality 0` (1,000 and 16,000) with the
#   kernels (KERNELS_BENCH_LIMIT, 110). Measured on one H100 (2026-12-25, docs/performance.md
#   "Change 3"): 01:09 UTC the first kernels (inputs transposed to batch-last around them),
#   01:20 with the prefetch and variants (the transposes cost more than the kernel), then the
#   kernels on the solver's own layout.
#   The closed loop's outcomes: `LOOP_ALGEBRAS="kernel scalar"` with algebra_loop.
# ab_worlds: `python -m benchmarks.worlds` side by side on the same seeded episodes, once per
#   arm: the shipped tree (DIR/ab_a) and each AB_ARMS entry NAME:KEY=VALUE[,KEY=VALUE...]
#   (space-separated entries; DIR/ab_NAME, each KEY=VALUE one --set), in AB_WORLDS (default
#   circle_crossing,groups,corridor,replay) for AB_PLANNERS (default lmpcc,gmpcc,shine),
#   AB_EPISODES (default 1024), AB_SEED (default 0), AB_PARALLEL worlds at a time per arm
#   (default 4); pair two arms' folders of a world with `python -m benchmarks.closed_loop_pair`
#   (issue 36). A call returns a few dozen files at most: tar DIR into $OUT.
#   Measured on one H100 (2026-12-25): two arms x four worlds x LMPCC and SHINE, 282 s.
# bench4096: `shine bench --episodes 4096`, all five planners in one call, one batch each
#   (a GPU's default chunk), with its wall time (issue 40 item 4; BENCH_LIMIT, default LIMIT).
# crowd: `python -m benchmarks.crowd_realism --search` over Social Force A, B, lambda and the
#   desired speed (400 points x 100 crowds, objective max(KS all, KS head-on, KS walking
#   speed)), then `shine bench` (LMPCC, Guidance-MPCC, SHINE; 256 paired corridor episodes) for
#   the 3 best points and the calibrated preset, 4 runs at a time (issue 38 item 4).
# drl_seeds: `shine train-drl --seeds DRL_SEEDS` (default 0,1,2, the reference's budget, one
#   vmapped program; a checkpoint per seed after every evaluation, so a run stopped by its limit
#   leaves its last one), then `python -m benchmarks.drl_seeds` on them: each seed and the
#   shipped weights in the corridor, reference and calibrated crowd, DRL_EPISODES paired
#   episodes (default 1000), and the ship rule's pick (issue 38 item 4). Each step has its own
#   limit (DRL_TRAIN_LIMIT, DRL_BENCH_LIMIT; default LIMIT); the bench runs only after a
#   finished training.
# drl_seeds_bench: that bench alone, on the checkpoints in DRL_SEEDS_DIR (default
#   DIR/drl_seeds), e.g. a later session's copy of an earlier one's.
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
# compile seconds in the results are compiles, not loads from the `shine` commands' cache
export SHINE_COMPILE_CACHE=off
profile=0 steprows=0 branch_rate=0 dedup=0 wires=0 algebra=0 algebra_loop=0 mpc_step=0 bench4096=0 kernels=0
for part in ${parts//,/ }; do
  case "$part" in
    worlds)
      timeout "$limit" python -m benchmarks.worlds --out "$out/worlds" --episodes 1024 \
        --parallel 5 --planners social_force,drl,lmpcc,gmpcc,shine > "$out/worlds.log" 2>&1 & ;;
    inflated)
      timeout "$limit" python -m benchmarks.worlds --out "$out/inflated" \
        --episodes "${INFLATED_EPISODES:-1024}" \
        --parallel 4 --worlds corridor,circle_crossing,groups,replay \
        --planners lmpcc,gmpcc,shine --set planner.inflation_confidence=0.95 \
        > "$out/inflated.log" 2>&1 & ;;
    ab_worlds)
      # the same seeded episodes in every arm: the shipped tree (a) and one arm per AB_ARMS
      # entry NAME:KEY=VALUE[,KEY=VALUE...]; pair two arms' world folders with
      # `python -m benchmarks.closed_loop_pair`
      arms="a: ${AB_ARMS:?ab_worlds needs AB_ARMS=\"NAME:KEY=VALUE[,KEY=VALUE] ...\"}"
      for arm in $arms; do
        name=${arm%%:*} sets=${arm#*:} extra=()
        for kv in ${sets//,/ }; do extra+=(--set "$kv"); done
        timeout "$limit" python -m benchmarks.worlds --out "$out/ab_$name" \
          --episodes "${AB_EPISODES:-1024}" --seed "${AB_SEED:-0}" --parallel "${AB_PARALLEL:-4}" \
          --worlds "${AB_WORLDS:-circle_crossing,groups,corridor,replay}" \
          --planners "${AB_PLANNERS:-lmpcc,gmpcc,shine}" "${extra[@]}" \
          > "$out/ab_$name.log" 2>&1 &
      done ;;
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
      te=${TUNE_EPISODES:-64} ts=${TUNE_STEPS:-4} tw=${TUNE_WINDOW:-0}
      pareto="--set diff.objective=pareto --set diff.steps=${TUNE_DIFF_STEPS:-0}"
      pareto="$pareto --set diff.window=$tw --set diff.time_weight=${TUNE_TIME_WEIGHT:-0.005}"
      pareto="$pareto --set scenario=${TUNE_SCENARIO:-corridor}"
      what="--params ${TUNE_PARAMS:-mpc.weights,consistency,pedestrian_margin,v_max}"
      what="$what --eval-episodes ${TUNE_EVAL:-4096} --set tune.eval_chunk=${TUNE_EVAL:-4096}"
      for est in ${TUNE_ESTIMATORS:-pathwise smoothed}; do
        if [ "$est" = pathwise ]; then
          timeout "$limit" python -m shine_cli tune --planner shine $what --episodes "$te" \
            --steps "$ts" $pareto --set tune.estimator=pathwise \
            --set tune.compare_cma="${TUNE_CMA:-false}" \
            --out "$out/tune_pathwise" > "$out/tune_pathwise.log" 2>&1 &
        else
          timeout "$limit" python -m shine_cli tune --planner shine $what --episodes "$te" \
            --steps "$(( ts > 1 ? ts - 1 : 1 ))" $pareto --set tune.estimator=smoothed \
            --set tune.smoothing_samples=2 --set tune.compare_random=false \
            --out "$out/tune_smoothed" > "$out/tune_smoothed.log" 2>&1 &
        fi
      done ;;
    tune_window)
      timeout "$limit" python -m benchmarks.tune_window --planner shine --episodes 8 \
        --windows 0,50,100 --steps 0 --samples 8 --out "$out/tune_window" \
        > "$out/tune_window.log" 2>&1 & ;;
    headroom)
      for sc in ${HEADROOM_SCENARIOS:-corridor crossflow}; do
        timeout "$limit" python -m shine_cli branches --scenario "$sc" --oracle \
          --episodes "${HEADROOM_EPISODES:-4096}" --set branches.decisions=1 \
          --set branches.oracle_chunk="${ORACLE_CHUNK:-256}" \
          --out "$out/headroom/$sc" > "$out/headroom_$sc.log" 2>&1 &
      done ;;
    finetune)
      ft="$out/finetune" sc=${FT_EVAL_SCENARIO:-crossflow}
      ev="--scenario $sc --seed 101 --episodes ${EVAL_EPISODES:-4096} --chunk ${EVAL_CHUNK:-2048}"
      ftcmd="python -m shine_cli finetune --scenario crossflow \
          --episodes ${FT_EPISODES:-256} --rounds ${FT_ROUNDS:-2} --steps 200 \
          --set branches.decisions=4 ${FT_IMITATION:+--imitation $FT_IMITATION} --out $ft"
      if [ "${FT_ONLY:-0}" = 1 ]; then
        timeout "$limit" bash -c "$ftcmd" > "$out/finetune.log" 2>&1 &
      else
        timeout "$limit" bash -c "$ftcmd && python -m shine_cli bench $ev --planners shine \
            --weights $ft/shine_finetuned.msgpack --out $ft/eval_finetuned" \
          > "$out/finetune.log" 2>&1 &
        timeout "$limit" bash -c "python -m shine_cli bench $ev --planners gmpcc,shine \
            --out $ft/eval_shipped && python -m shine_cli bench $ev --planners gmpcc \
            --set planner.heuristic=H0_rule --out $ft/eval_h0_rule" \
          > "$out/finetune_baselines.log" 2>&1 &
      fi ;;
    finetune_eval)
      ft="${FT_DIR:-$out/finetune}"
      for sc in ${FT_EVAL_SCENARIO:-crossflow}; do
        ev="--scenario $sc --seed 101 --episodes ${EVAL_EPISODES:-4096} --chunk ${EVAL_CHUNK:-2048}"
        timeout "$limit" python -m shine_cli bench $ev --planners shine \
          --weights "$ft/shine_finetuned.msgpack" --out "$out/finetune_$sc/eval_finetuned" \
          > "$out/finetune_eval_$sc.log" 2>&1 &
        timeout "$limit" bash -c "python -m shine_cli bench $ev --planners gmpcc,shine \
            --out $out/finetune_$sc/eval_shipped && python -m shine_cli bench $ev \
            --planners gmpcc --set planner.heuristic=H0_rule --out $out/finetune_$sc/eval_h0_rule" \
          > "$out/finetune_eval_baselines_$sc.log" 2>&1 &
      done ;;
    wires) wires=1 ;;
    algebra) algebra=1 ;;
    algebra_loop) algebra_loop=1 ;;
    mpc_step) mpc_step=1 ;;
    bench4096) bench4096=1 ;;
    kernels) kernels=1 ;;
    crowd)
      timeout "$limit" python -m benchmarks.crowd_realism --out "$out/crowd" --search \
        --search-episodes 100 --robot-outcomes 3 --robot-episodes 256 \
        --robot-planners lmpcc,gmpcc,shine > "$out/crowd.log" 2>&1 & ;;
    drl_seeds)
      ds="$out/drl_seeds"
      { timeout "${DRL_TRAIN_LIMIT:-$limit}" python -m shine_cli train-drl \
          --seeds "${DRL_SEEDS:-0,1,2}" --out "$ds" > "$out/drl_seeds_train.log" 2>&1 \
        && timeout "${DRL_BENCH_LIMIT:-$limit}" python -m benchmarks.drl_seeds --dir "$ds" \
          --out "$ds" --episodes "${DRL_EPISODES:-1000}" > "$out/drl_seeds_bench.log" 2>&1
      } & ;;
    drl_seeds_bench)
      ds="${DRL_SEEDS_DIR:-$out/drl_seeds}"
      timeout "${DRL_BENCH_LIMIT:-$limit}" python -m benchmarks.drl_seeds --dir "$ds" \
        --out "$ds" --episodes "${DRL_EPISODES:-1000}" > "$out/drl_seeds_bench.log" 2>&1 & ;;
    profile) profile=1 ;;
    branch_rate) branch_rate=1 ;;
    dedup) dedup=1 ;;
    steprows) steprows=1 ;;
    *) echo "gpu_session.sh: unknown part $part (worlds, inflated, ab_worlds, branches, branch_rate, dedup, replay, headroom, finetune, finetune_eval, attack, tune, crowd, drl_seeds, drl_seeds_bench, tune_window, profile, steprows, wires, algebra, algebra_loop, mpc_step, bench4096, kernels)" >&2
       exit 2 ;;
  esac
done
wait
if [ "$profile" = 1 ]; then
  timeout "${PROFILE_LIMIT:-$limit}" python -m benchmarks.profile --out "$out/profile" \
    --batches 256,4096,16384 --repeats 3 > "$out/profile.log" 2>&1
fi
if [ "$steprows" = 1 ]; then
  timeout "${STEP_LIMIT:-200}" python -m benchmarks.profile --out "$out/steprows" \
    --parts step --planners "${STEP_PLANNERS:-shine,lmpcc}" --batches 4096,16384 --repeats 3 --no-phases \
    --no-ceilings > "$out/steprows.log" 2>&1
  timeout "${MPC_LIMIT:-150}" python -m benchmarks.mpc --out "$out/mpc" --problems 50 \
    --quality 50 > "$out/mpc.log" 2>&1
fi
if [ "$wires" = 1 ]; then
  timeout "${WIRES_LIMIT:-400}" python -m benchmarks.profile --out "$out/wires" \
    --parts guidance,step --planners shine --batches 256,4096,16384 --no-phases \
    --repeats 5 --no-ceilings --against planner.straight_wires=false > "$out/wires.log" 2>&1
fi
if [ "$algebra" = 1 ]; then
  for u in 5 1; do
    timeout "${ALGEBRA_MPC_LIMIT:-110}" python -m benchmarks.profile --out "$out/algebra_mpc_u$u" \
      --parts mpc --mpc-variants fixed --batches 4096,16384 --repeats 3 --no-phases \
      --no-ceilings --set run.stage_unroll="$u" --against run.stage_algebra=scalar \
      > "$out/algebra_mpc_u$u.log" 2>&1
  done
  timeout "${ALGEBRA_STEP_LIMIT:-170}" python -m benchmarks.profile --out "$out/algebra_step" \
    --parts step --planners shine,lmpcc --batches 4096 --repeats 3 --no-phases --no-ceilings \
    --against run.stage_algebra=scalar > "$out/algebra_step.log" 2>&1
  timeout "${ALGEBRA_BENCH_LIMIT:-150}" python -m shine_cli bench --episodes 4096 \
    --planners lmpcc,shine --out "$out/algebra_bench" > "$out/algebra_bench.log" 2>&1
  timeout "${ALGEBRA_UNROLL_LIMIT:-60}" python -m benchmarks.profile \
    --out "$out/algebra_mpc_u30" --parts mpc --mpc-variants fixed --batches 16384 --repeats 3 \
    --no-phases --no-ceilings --set run.stage_unroll=30 \
    --set run.stage_algebra=scalar > "$out/algebra_mpc_u30.log" 2>&1
fi
if [ "$dedup" = 1 ]; then
  timeout "${DEDUP_LIMIT:-150}" python -m benchmarks.dedup --out "$out/dedup" --repeats 200 \
    --guidance-batches "${DEDUP_BATCHES:-256,4096,16384}" ${DEDUP_GUIDANCE_ONLY:+--guidance-only} \
    > "$out/dedup.log" 2>&1
fi
if [ "$branch_rate" = 1 ]; then
  for sc in ${BRANCH_RATE_SCENARIOS:-crossflow corridor}; do
    start=$(date +%s)
    timeout "${BRANCH_RATE_LIMIT:-240}" python -m shine_cli branches --scenario "$sc" \
      --episodes "${BRANCH_RATE_EPISODES:-1024}" \
      --set branches.decisions="${BRANCH_RATE_DECISIONS:-4}" \
      --out "$out/branch_rate/$sc" > "$out/branch_rate_$sc.log" 2>&1
    echo "rc $? wall_s $(( $(date +%s) - start ))" >> "$out/branch_rate_$sc.log"
  done
fi
if [ "$algebra_loop" = 1 ]; then
  for alg in ${LOOP_ALGEBRAS:-scalar matrix}; do
    timeout "${LOOP_LIMIT:-260}" python -m benchmarks.closed_loop --out "$out/loop_$alg" \
      --planners shine,lmpcc --episodes 4096 --repeats 1 \
      --set run.stage_algebra="$alg" > "$out/loop_$alg.log" 2>&1
  done
fi
if [ "$mpc_step" = 1 ]; then
  timeout "${MPC_STEP_LIMIT:-200}" python -m benchmarks.profile --out "$out/mpc_step" \
    --parts mpc_step,mpc --mpc-variants fixed --batches 4096,16384 --phase-batches 16384 \
    --repeats 3 --no-ceilings --set run.stage_unroll=5 --set run.stage_algebra=scalar \
    --against run.stage_algebra=matrix > "$out/mpc_step.log" 2>&1
fi
if [ "$bench4096" = 1 ]; then
  timeout "${BENCH_LIMIT:-$limit}" python -m shine_cli bench --episodes 4096 \
    --out "$out/bench4096" > "$out/bench4096.log" 2>&1
fi
if [ "$kernels" = 1 ]; then
  timeout "${KERNELS_CHECK_LIMIT:-80}" python -m benchmarks.stage_kernels \
    --out "$out/stage_kernels" --batches ${KERNELS_CHECK_BATCHES:-4096 16384} \
    --algebras scalar,kernel --kernel-variants "${KERNEL_VARIANTS:-128,64}" \
    > "$out/stage_kernels.log" 2>&1
  timeout "${KERNELS_MPC_LIMIT:-80}" python -m benchmarks.profile --out "$out/kernels_mpc" \
    --parts mpc --mpc-variants fixed --batches 4096 --repeats 3 --no-ceilings \
    --set run.stage_unroll=5 --set run.stage_algebra=scalar --against run.stage_algebra=kernel \
    > "$out/kernels_mpc.log" 2>&1
  timeout "${KERNELS_STEP_LIMIT:-220}" python -m benchmarks.profile --out "$out/kernels_step" \
    --parts step --planners lmpcc,shine --batches 4096 --repeats 3 --no-phases --no-ceilings \
    --against run.stage_algebra=kernel > "$out/kernels_step.log" 2>&1
  timeout "${KERNELS_BENCH_LIMIT:-110}" python -m benchmarks.mpc --out "$out/kernels_bench" \
    --problems 50 --quality 0 --set run.stage_algebra=kernel > "$out/kernels_bench.log" 2>&1
fi
date -u >> "$out/gpu.txt"
