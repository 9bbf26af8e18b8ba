#!/usr/bin/env bash
# The paper-budget comparison (experiments/compare.py --preset paper with its current defaults: the design's
# 20 reported seeds and each learner's tuning grid on seeds 100..104; the stored docs/results/compare_paper/
# folders were made by it when those defaults were 5 seeds and step sizes alone, with eq. 4 in every RIS row)
# split into one process per (time-limit mode, task, algorithm), run PARALLEL at a time, each
# writing into its own folder under ROOT/<mode>/<task>_<algo>. A finished program is saved at once, so
# running this again resumes where a kill stopped it. Afterwards, collect every folder's runs_*.npz (tuning
# programs: runs_tune_*.npz) into one folder and run the same compare.py command there: every program is reused and the
# tables cover all tasks.
#
#   bash benchmarks/paper_comparison_jobs.sh ROOT [PARALLEL [PATTERN]]
#
# PATTERN (a grep -E pattern over "MODE TASK ALGO") picks some of the jobs, e.g. "^limit MountainCar";
# the default picks every classic-control job, and "Humanoid" the Humanoid ones (a GPU's work). Humanoid's
# folders are collected apart from the classic ones (their own budget, tuning seeds and joint tuning), and
# tabled with the command the README gives for the Humanoid rows.
#
# SAC and every Humanoid job run on the accelerator when one is visible, everything else on the CPU
# (JAX_PLATFORMS=cpu): small networks, one environment step at a time. The Humanoid jobs (pattern
# "Humanoid") run each learner's multipliers on the tuning and reported seeds as one program
# (--tune-joint: one MJX compile per learner) at HUMANOID_EPISODES episodes (default: the paper's 5,000)
# with HUMANOID_TUNE_SEEDS tuning seeds (default 3), all of them at once on the one accelerator.
# SEGMENTS=N (a divisor of every run's logging chunks, e.g. 4 of 20) runs every program in N checkpointed
# segments (compare.py --segments): a killed job, run again, resumes its program from the last save.
set -uo pipefail
root=${1:?usage: paper_comparison_jobs.sh ROOT [PARALLEL [PATTERN]]}
parallel=${2:-8}
pattern=${3:-"^[a-z]+ (CartPole|MountainCar|Pendulum)"}
here=$(cd "$(dirname "$0")/.." && pwd)
mkdir -p "$root"

jobs=()
# the paper's Humanoid set first: the longest programs, all on the one accelerator at once
for algo in ris-off-pnac ris-off-pac ppo sac a3c; do jobs+=("limit Humanoid $algo"); done
for task in Pendulum-v1 CartPole-v0 MountainCar-v0; do  # the longest (Pendulum, 200k steps) first
  algos="ris-off-pac ris-off-pnac ris-off-pac-64x64 a3c ppo pg"
  [ "$task" = Pendulum-v1 ] && algos="sac $algos"
  for algo in $algos; do jobs+=("limit $task $algo"); done
done
for task in CartPole-v0 MountainCar-v0; do  # PG needs a time limit; Pendulum has no terminal state
  for algo in ris-off-pac ris-off-pnac ris-off-pac-64x64 a3c ppo; do jobs+=("nolimit $task $algo"); done
done

run_one() {
  mode=$1 task=$2 algo=$3
  out="$root/$mode/${task}_${algo}"
  flags=()
  [ "$mode" = nolimit ] && flags+=(--no-time-limit)
  [ -n "${SEGMENTS:-}" ] && flags+=(--segments "$SEGMENTS")
  platform=cpu
  [ "$algo" = sac ] && platform=""
  if [ "$task" = Humanoid ]; then
    platform=""
    flags+=(--episodes "Humanoid=${HUMANOID_EPISODES:-5000}" --tune-joint)
    flags+=(--tune-seeds $(seq 100 $((99 + ${HUMANOID_TUNE_SEEDS:-3}))))
  fi
  mkdir -p "$out"
  start=$(date +%s)
  JAX_PLATFORMS=$platform XLA_PYTHON_CLIENT_PREALLOCATE=false ${PYTHON:-python3} "$here/experiments/compare.py" \
    --preset paper --tasks "$task" --algos "$algo" "${flags[@]}" --out "$out" --quiet >"$out/log.txt" 2>&1
  echo "$mode $task $algo rc=$? wall_s=$(($(date +%s) - start))" >>"$root/done.txt"
}
export -f run_one
export root here
printf '%s\n' "${jobs[@]}" | grep -E "$pattern" | xargs -P "$parallel" -I{} bash -c 'run_one {}'
