#!/bin/bash
# Merges every part an auvpilot campaign array wrote into OUT_DIR: summary.txt, summary.csv,
# runs.json and campaign.png, the same files an unsharded run writes. Queued by submit.sh with
# --dependency=afterok on the array, so it runs once every shard has succeeded.
#
#   sbatch --dependency=afterok:ARRAY_JOB_ID merge.sbatch OUT_DIR [RESULT_DIR]
#SBATCH --job-name=auvpilot-merge
#SBATCH --cpus-per-task=1
#SBATCH --output=auvpilot-merge-%j.out
set -euo pipefail
if [ $# -lt 1 ]; then
    echo "usage: sbatch merge.sbatch OUT_DIR [RESULT_DIR]" >&2
    exit 2
fi
exec "${AUVPILOT:-auvpilot}" campaign merge "$1" --out "${2:-$1}"
