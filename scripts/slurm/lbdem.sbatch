#!/bin/bash
#SBATCH --job-name=lbdem
#SBATCH --time=24:00:00
#SBATCH --cpus-per-task=16          # lbdem's pool: SLURM_CPUS_PER_TASK threads
#SBATCH --signal=B:USR1@300         # 5 minutes' warning: lbdem checkpoints and exits 75
#SBATCH --requeue
#SBATCH --open-mode=append
#SBATCH --output=lbdem.%j.out
# Usage: sbatch lbdem.sbatch JOB.toml [more `lbdem run` arguments]

echo "job $SLURM_JOB_ID, restart ${SLURM_RESTART_COUNT:-0}: lbdem run $*"
# Slurm's KillWait (the seconds between its SIGTERM and SIGKILL), for lbdem's stop checkpoint.
export SLURM_KILL_WAIT="${SLURM_KILL_WAIT:-$(scontrol show config 2>/dev/null | awk '/^KillWait/ {print $3}')}"
# In the background: --signal=B: signals only this shell, which runs a trap only between
# commands; the trap passes the warning on to lbdem.
lbdem run "$@" &
pid=$!
trap 'kill -USR1 $pid' USR1
wait $pid; code=$?
while [ $code -eq 138 ]; do wait $pid; code=$?; done   # 128 + USR1: the trap cut the wait short
echo "job $SLURM_JOB_ID: lbdem exited with $code"
if [ $code -eq 75 ]; then scontrol requeue "$SLURM_JOB_ID"; fi   # resumes from the newest checkpoint
exit $code
