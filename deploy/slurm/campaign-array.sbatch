#!/bin/bash
# One shard of an auvpilot campaign, as one task of a Slurm job array.
#
#   sbatch --array=1-N --export=ALL,AUVPILOT_SHARD_COUNT=N campaign-array.sbatch CAMPAIGN.toml OUT_DIR [ARGS...]
#
# `auvpilot campaign` reads its shard from SLURM_ARRAY_TASK_ID (with AUVPILOT_SHARD_COUNT set,
# the task id is the shard number, so `--array=3` reruns shard 3 alone) and its worker threads
# from SLURM_CPUS_PER_TASK, and writes OUT_DIR/part-I-of-N.json atomically: a task that is killed
# leaves no partial part, and a rerun replaces the part. submit.sh queues the array and the merge.
#SBATCH --job-name=auvpilot-campaign
#SBATCH --cpus-per-task=1
#SBATCH --output=auvpilot-campaign-%A_%a.out
set -euo pipefail
if [ $# -lt 2 ]; then
    echo "usage: sbatch --array=1-N campaign-array.sbatch CAMPAIGN.toml OUT_DIR [campaign args...]" >&2
    exit 2
fi
campaign_file=$1
out_dir=$2
shift 2
exec "${AUVPILOT:-auvpilot}" campaign "$campaign_file" --out "$out_dir" "$@"
