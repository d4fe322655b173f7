#!/bin/bash
#SBATCH --job-name=lbdem-ensemble
#SBATCH --time=24:00:00
#SBATCH --cpus-per-task=16          # lbdem's pool: SLURM_CPUS_PER_TASK threads
#SBATCH --signal=B:USR1@300         # 5 minutes' warning: lbdem checkpoints and exits 75
#SBATCH --requeue
#SBATCH --open-mode=append
#SBATCH --output=lbdem.%A_%a.out
# Usage: sbatch --array=0-2 ensemble.sbatch TEMPLATE.toml VALUE0 VALUE1 VALUE2
# Array task k runs TEMPLATE.toml with @VALUE@ replaced by VALUEk and @TASK@ by k, written
# beside the template as TEMPLATE-k.toml (so that its `[start] from` path still holds).

k=$SLURM_ARRAY_TASK_ID
task="${SLURM_ARRAY_JOB_ID}_$k"   # not SLURM_JOB_ID: the array's own id is also its last task's
values=("${@:2}")
job="${1%.toml}-$k.toml"
sed -e "s/@VALUE@/${values[$k]}/g" -e "s/@TASK@/$k/g" "$1" > "$job"
echo "job $SLURM_JOB_ID (task $task), restart ${SLURM_RESTART_COUNT:-0}: lbdem run $job"
# Slurm's KillWait (the seconds between its SIGTERM and SIGKILL), for lbdem's stop checkpoint.
export SLURM_KILL_WAIT="${SLURM_KILL_WAIT:-$(scontrol show config 2>/dev/null | awk '/^KillWait/ {print $3}')}"
# In the background: --signal=B: signals only this shell, which runs a trap only between
# commands; the trap passes the warning on to lbdem.
lbdem run "$job" &
pid=$!
trap 'kill -USR1 $pid' USR1
wait $pid; code=$?
while [ $code -eq 138 ]; do wait $pid; code=$?; done   # 128 + USR1: the trap cut the wait short
echo "job $SLURM_JOB_ID (task $task): lbdem exited with $code"
if [ $code -eq 75 ]; then scontrol requeue "$task"; fi   # this task alone, from its newest checkpoint
exit $code
