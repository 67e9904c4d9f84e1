#!/usr/bin/env bash
# The GPU measurements of docs/performance.md, for a machine with JAX and CUDA but no
# MuJoCo (carry the MuJoCo/MJX wheels in .whl/, see README "GPU use"). Each step has its own
# deadline, so one slow step leaves the others' results; logs and JSON go to OUT.
#   bash scripts/gpu_check.sh OUT PARTS
# PARTS, any of:
#   E  the env at ENV_BATCHES envs (default 4k, 65k and 262k) under ENV_PHYSICS (default: MJX
#      as the env runs it, mjx.step per substep, and the pass-through reference; mjx_<variant>
#      for a physics variant), and what the contacts cost, piece by piece and per variant; with
#      ENV_XLA (XLA flags, e.g. XLA's default command buffers and loops and conditionals too,
#      --xla_gpu_enable_command_buffer=FUSION,CUBLAS,CUBLASLT,CUSTOM_CALL,CUDNN,DYNAMIC_SLICE_FUSION,WHILE,CONDITIONAL)
#      the default physics again under those flags, ENV_XLA_S seconds (default 100)
#   T  training throughput (rollout + PPO update) at 65,536 envs, for each of TRAIN_PHYSICS
#      (default scene): a physics variant, or VARIANT@SUBSTEP with EnvConfig.mjx_substep, or
#      VARIANT@warp on MuJoCo Warp (EnvConfig.mjx_impl "warp"; needs warp-lang, e.g. its wheel in .whl/),
#      each with +ENDINGS for bench_env.py's switches (e.g. scene+_own_loop);
#      with TRAIN_PARTS (e.g. default,bf16act: bench_train.py --parts), the scene's rollout and
#      update timed apart under each variant, TRAIN_PARTS_S seconds in all (default 150)
#   W  wall-clock to 0.95 and 0.99 success for BCTD+MAPPO and MAPPO, preset paper
#   2  Table 2 on the paper preset, SEEDS seeds (default 3), METHODS' rows, NETWORK (default mlp)
#      networks for the MAPPO rows
#   D  the obstacle-density sweep: MAPPO and BCTD+MAPPO, SEEDS seeds, half/default/double
#   P  the demonstrations study on the paper preset: ARMS (default scratch,bctd,kl) taught by
#      TEACHERS (default apf,apf_slots), DEMO_SEEDS seeds (default 5), MLP networks; trained
#      only (the comparison is made where the `study` extra is installed, from the runs in
#      OUT/demos_runs.tgz, by the same command without --train-only); DEMO_SET adds options
#      (e.g. "--scene FILE"), DEMOS_OUT is its run folder (default /tmp/demos)
#   C  the swarm's compile at SWARM_N (default 32) on SWARM_BATCH envs: each env piece alone
#      (scripts/profile_compile.py, PIECE_S seconds each, default 90), then, COMPILE_S
#      seconds each (default 150), the env step with XLA's autotuning off and the reset's
#      optimised HLO dumped (OUT/slow_modules.tgz), then env step and MAPPO iteration as run
#   I  the swarm's MAPPO-iteration compile at SWARM_N (default 32) on SWARM_BATCH envs (each
#      bench_swarm run times the env step first), ITER_S seconds each (default 170): its rollout
#      and update compiled apart (--parts), then apart again with XLA's autotuning off, with
#      what is sensed nearest always by top_k (--rank-limit 0) and with MJX's own contact rows
#      (--own-rows), then the iteration as run; ITER_HOWS picks and orders them (default
#      "parts no_autotune top_k own_rows as_run")
#   S  swarms: env and MAPPO-iteration throughput at SWARM_N pursuers (default 32,16,64) on
#      SWARM_BATCH envs (default 8192; the iteration on SWARM_TRAIN_BATCH, 2048), contacts capped at two per body
#   8  train the 8-pursuer swarm scene (8 pursuers, 2 evaders, 8 obstacles; MAPPO, entity
#      networks, 8,8,2 sensed) into SWARM8_RUN (default /tmp/swarm8) for SWARM8_S seconds at
#      most: the start of R's curriculum; the run ends in OUT/swarm8_run.tgz
#   R  train the 32-pursuer swarm scene (32, 8, 32; the same method) into SWARM_RUN (default
#      /tmp/swarm32; resumed when it holds a run) for SWARM_TRAIN_S seconds at most, from the
#      networks of the run in SWARM_INIT (--init-from), by default part 8's run when it has
#      one; the run ends in OUT/swarm32_run.tgz. Its entropy bonus is SWARM_R_ENT (default 0:
#      fine-tuned with the preset's 0.01, the CPU run's entropy rose and its training success fell)
# Both on SWARM_ENVS envs (default 2048), entity networks combining by SWARM_COMBINER
# (default attention, which learned the 8-pursuer swarm faster on the CPU). A run is
# archived with its newest checkpoint only.
# STEPS overrides the training budget of W, 2 and D (env steps per method); METHODS the
# order of Table 2's rows (the learners first, so a step cut off by its deadline keeps them).
# PROFILE_BATCH and TRAIN_BATCH (default 65536) size E's profile and T; with small sizes
# everywhere the script runs on a CPU too, to try the parts before a GPU call.
# The logs end in OUT/logs.tgz.
set -u
out=${1:?output folder}
parts=${2:-ET}
mkdir -p "$out"
. scripts/device_setup.sh
steps=${STEPS:-}
budget=""
[[ -n $steps ]] && budget="--total-env-steps $steps"
quiet() { grep -v "Failed to import" "$1" | tail -${2:-12}; }  # MJX's note when warp-lang is absent
if [[ $parts == *E* ]]; then
  timeout ${ENV_S:-200} python3 scripts/bench_env.py --batches ${ENV_BATCHES:-4096,65536,262144} --steps 100 --repeats 2 \
    --physics ${ENV_PHYSICS:-mjx,mjx_step,pass_through} --out "$out/bench_env.json" > "$out/bench_env.log" 2>&1; quiet "$out/bench_env.log" 16
  if [[ -n ${ENV_XLA:-} ]]; then  # the default physics again, under these XLA flags
    XLA_FLAGS="${XLA_FLAGS:-} $ENV_XLA" timeout ${ENV_XLA_S:-100} python3 scripts/bench_env.py \
      --batches ${ENV_BATCHES:-4096,65536,262144} --steps 100 --repeats 2 --physics mjx \
      --out "$out/bench_env_xla.json" > "$out/bench_env_xla.log" 2>&1; quiet "$out/bench_env_xla.log" 6
  fi
  timeout ${PROFILE_S:-150} python3 scripts/profile_contacts.py --batch ${PROFILE_BATCH:-65536} --steps 10 \
    --out "$out/profile_contacts.json" > "$out/profile_contacts.log" 2>&1; quiet "$out/profile_contacts.log"
fi
if [[ $parts == *T* ]]; then
  for spec in ${TRAIN_PHYSICS:-scene}; do  # VARIANT[@SUBSTEP][+ENDINGS] (EnvConfig.mjx_substep, bench_env.py's endings)
    switches=; [[ $spec == *+* ]] && switches=${spec#*+}; bare=${spec%%+*}
    variant=${bare%@*}; substep=auto; [[ $bare == *@* ]] && substep=${bare#*@}
    impl=jax; [[ $substep == warp ]] && impl=warp && substep=auto
    name=bench_train; [[ $spec != scene ]] && name=bench_train_${variant}_${substep}_${impl}${switches}
    timeout ${TRAIN_S:-120} python3 scripts/bench_train.py --batches ${TRAIN_BATCH:-65536} --repeats 2 --updates 5 \
      --physics-variant "$variant" --mjx-substep "$substep" --mjx-impl $impl --switches "$switches" \
      --out "$out/$name.json" > "$out/$name.log" 2>&1
    quiet "$out/$name.log" 4
  done
  if [[ -n ${TRAIN_PARTS:-} ]]; then  # the rollout and the update timed apart, under each variant
    timeout ${TRAIN_PARTS_S:-150} python3 scripts/bench_train.py --batches ${TRAIN_BATCH:-65536} --parts $TRAIN_PARTS \
      --out "$out/bench_train_parts.json" > "$out/bench_train_parts.log" 2>&1; quiet "$out/bench_train_parts.log" 4
  fi
fi
if [[ $parts == *W* ]]; then
  timeout ${RUNS_S:-250} python3 scripts/bench.py --skip env,train $budget --out /tmp/bench_runs \
    > "$out/bench_runs.log" 2>&1; quiet "$out/bench_runs.log" 6; cp /tmp/bench_runs/bench.json "$out/bench_runs.json"
fi
if [[ $parts == *2* ]]; then
  t2=/tmp/table2_${NETWORK:-mlp}
  timeout ${TABLE_S:-560} python3 -m mjx_pursuit.cli table2 --preset paper --seeds ${SEEDS:-3} $budget --methods ${METHODS:-bctd_mappo,mappo,apf_mappo,chase,apf,qmix,maddpg} \
    --network ${NETWORK:-mlp} --out $t2 > "$out/table2.log" 2>&1; quiet "$out/table2.log" 20
  cp $t2/table2.json $t2/table2.md $t2/curves.png "$out/" 2>/dev/null
  (cd $t2 && find . -name summary.json -o -name metrics.jsonl -o -name pretrain.jsonl | tar czf "$out/table2_runs.tgz" -T -)
fi
if [[ $parts == *D* ]]; then
  timeout ${DENSITY_S:-560} python3 scripts/density_sweep.py --preset paper --seeds ${SEEDS:-3} $budget \
    --out /tmp/density > "$out/density.log" 2>&1; quiet "$out/density.log" 8
  cp /tmp/density/density.json /tmp/density/density.png "$out/" 2>/dev/null
  (cd /tmp/density && find . -name summary.json -o -name metrics.jsonl | tar czf "$out/density_runs.tgz" -T -)
fi
if [[ $parts == *P* ]]; then
  demos=${DEMOS_OUT:-/tmp/demos}
  timeout ${DEMOS_S:-560} python3 scripts/demonstrations.py --preset paper --stage final --train-only \
    --seeds ${DEMO_SEEDS:-5} --teachers ${TEACHERS:-apf,apf_slots} --arms ${ARMS:-scratch,bctd,kl} \
    --total-env-steps ${STEPS:-2000000} ${DEMO_SET:-} --no-progress --out "$demos" > "$out/demos.log" 2>&1
  quiet "$out/demos.log" 8
  (cd "$demos" && find . \( -name summary.json -o -name metrics.jsonl -o -name pretrain.jsonl -o -name config.json \
    -o -name scene.xml -o -type l \) -print | tar czf "$out/demos_runs.tgz" -T -)
fi
if [[ $parts == *S* ]]; then
  timeout ${SWARM_S:-300} python3 scripts/bench_swarm.py --pursuers ${SWARM_N:-32,16,64} --batch ${SWARM_BATCH:-8192} \
    --steps 10 --train-batch ${SWARM_TRAIN_BATCH:-2048} --out "$out/bench_swarm.json" > "$out/bench_swarm.log" 2>&1; quiet "$out/bench_swarm.log" 8
fi
if [[ $parts == *C* ]]; then
  # The swarm's compile at SWARM_N: each env piece alone; the env step with autotuning off
  # and the reset's modules dumped (with autotuning off XLA writes the reset's optimised HLO
  # before code generation, where its slow compile was, so a cut-off run keeps it); then env
  # step and MAPPO iteration as a user runs them, autotuning on.
  timeout $(( ${PIECE_S:-90} * 6 + 60 )) python3 scripts/profile_compile.py --pursuers ${SWARM_N:-32} \
    --batch ${SWARM_BATCH:-8192} --timeout ${PIECE_S:-90} --pieces place,nearest_obstacles_ranks,nearest_obstacles_top_k,observe,global_state,reset \
    --out "$out/profile_compile.json" > "$out/profile_compile.log" 2>&1; quiet "$out/profile_compile.log" 8
  timeout ${COMPILE_S:-150} env XLA_FLAGS="${XLA_FLAGS:-} --xla_gpu_autotune_level=0 --xla_dump_to=/tmp/slow_modules --xla_dump_hlo_module_re=jit_reset" \
    python3 scripts/bench_swarm.py --pursuers ${SWARM_N:-32} --batch ${SWARM_BATCH:-8192} --steps 5 \
    --no-train --out "$out/swarm_compile_no_autotune.json" > "$out/swarm_compile_no_autotune.log" 2>&1
  quiet "$out/swarm_compile_no_autotune.log" 6
  [[ -d /tmp/slow_modules ]] && (cd /tmp && find slow_modules -type f -name "*jit_reset*optimizations*.txt" ! -name "*buffer-assignment*" ! -name "*memory-usage*" -size -40M | tar czf "$out/slow_modules.tgz" -T -)
  timeout ${COMPILE_S:-150} python3 scripts/bench_swarm.py --pursuers ${SWARM_N:-32} --batch ${SWARM_BATCH:-8192} --steps 5 \
    --train-batch ${SWARM_TRAIN_BATCH:-8192} --out "$out/swarm_compile.json" > "$out/swarm_compile.log" 2>&1
  quiet "$out/swarm_compile.log" 6
fi
if [[ $parts == *I* ]]; then
  declare -A iter_flags=([top_k]="--parts --rank-limit 0" [own_rows]="--parts --own-rows" [as_run]=""
                         [parts]="--parts" [no_autotune]="--parts")
  for what in ${ITER_HOWS:-parts no_autotune top_k own_rows as_run}; do
    how=$what:${iter_flags[$what]}; name=swarm_iteration_$what
    xla=${XLA_FLAGS:-}; [[ $what == no_autotune ]] && xla="$xla --xla_gpu_autotune_level=0"
    XLA_FLAGS=$xla timeout ${ITER_S:-170} python3 scripts/bench_swarm.py --pursuers ${SWARM_N:-32} --batch ${SWARM_BATCH:-8192} \
      --steps 5 --train-batch ${SWARM_BATCH:-8192} ${how#*:} --out "$out/$name.json" > "$out/$name.log" 2>&1
    quiet "$out/$name.log" 4
  done
fi
# swarm NAME RUN SECONDS INIT ENT BUILDER-ARGS...: train (or resume) one swarm run, entropy
# coefficient ENT (empty: the preset's), and archive it.
swarm() {
  local name=$1 run=$2 secs=$3 init=$4 ent=$5 how; shift 5
  if [[ -f $run/config.json ]]; then
    how=(--resume --scene "$run/scene.xml")
  else
    python3 -m mjx_pursuit.scene.builder "/tmp/$name.xml" "$@" --arena-half scaled --max-contacts auto \
      --overwrite > /dev/null
    how=(--scene "/tmp/$name.xml")
    [[ -n $init && -f $init/config.json ]] && how+=(--init-from "$init")
  fi
  timeout "$secs" python3 -m mjx_pursuit.cli train --method mappo --preset paper "${how[@]}" \
    --sense 8,8,2 --set ppo.combiner=${SWARM_COMBINER:-attention} --set ppo.num_envs=${SWARM_ENVS:-2048} --set eval_episodes=512 --set ppo.actor_lr=3e-4 ${ent:+--set ppo.ent_coef=$ent} ${budget:---total-env-steps 200000000} --out "$run" \
    > "$out/${name}_train.log" 2>&1; quiet "$out/${name}_train.log" 6
  local newest
  newest=$(ls -d "$run"/checkpoints/* 2>/dev/null | sort -V | tail -1)
  (cd "$run" && find . -path ./checkpoints -prune -o -type f -print | { cat; [[ -n $newest ]] && echo "./checkpoints/$(basename "$newest")"; } \
    | tar czf "$out/${name}_run.tgz" -T -)
}
swarm8=${SWARM8_RUN:-/tmp/swarm8}
if [[ $parts == *8* ]]; then
  swarm swarm8 "$swarm8" ${SWARM8_S:-300} "" "" --pursuers 8 --obstacles 8 --evaders 2
fi
if [[ $parts == *R* ]]; then
  swarm swarm32 "${SWARM_RUN:-/tmp/swarm32}" ${SWARM_TRAIN_S:-300} "${SWARM_INIT:-$swarm8}" "${SWARM_R_ENT:-0}" --pursuers 32 --obstacles 32 --evaders 8
fi
# The logs as one archive: fewer files to copy back from a remote GPU machine.
(cd "$out" && ls *.log >/dev/null 2>&1 && tar czf logs.tgz *.log && rm -f *.log)
ls "$out"
