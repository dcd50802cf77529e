#!/bin/bash
# Queues an auvpilot campaign on Slurm: a job array of one task per shard, and a merge job that
# runs when every task has succeeded (--dependency=afterok). Prints the two job ids.
#
#   deploy/slurm/submit.sh [--tasks N] [--cpus-per-task C] [--array LIST] [--partition P]
#                          [--time LIMIT] CAMPAIGN.toml OUT_DIR [-- campaign args...]
#
#   --tasks N          shards (array tasks), default 4
#   --cpus-per-task C  CPUs per task, the campaign's worker threads (default 1)
#   --array LIST       the shards to run, default 1-N; `--array 2,3` reruns shards 2 and 3
#                      (what `auvpilot campaign merge OUT_DIR` lists as missing) and merges again
#   --partition P, --time LIMIT   passed to sbatch
#
# The `auvpilot` binary is the one on PATH or $AUVPILOT; OUT_DIR must be on a file system every
# node sees. Task logs go to OUT_DIR/slurm-ARRAYID_TASK.out.
set -euo pipefail
here=$(cd "$(dirname "$0")" && pwd)

tasks=4
cpus=1
array=
extra=()
usage() {
    sed -n '2,16p' "$0" | sed 's/^# \{0,1\}//' >&2
    exit 2
}
while [ $# -gt 0 ]; do
    case $1 in
        --tasks) tasks=${2:?--tasks needs a number}; shift 2 ;;
        --cpus-per-task) cpus=${2:?--cpus-per-task needs a number}; shift 2 ;;
        --array) array=${2:?--array needs a list}; shift 2 ;;
        --partition) extra+=(--partition "${2:?}"); shift 2 ;;
        --time) extra+=(--time "${2:?}"); shift 2 ;;
        -h|--help) usage ;;
        --) break ;;
        -*) echo "submit.sh: unknown option $1" >&2; usage ;;
        *) break ;;
    esac
done
[ $# -ge 2 ] || usage
for value in "--tasks $tasks" "--cpus-per-task $cpus"; do
    case ${value#* } in
        ''|*[!0-9]*|0) echo "submit.sh: $value: must be a whole number >= 1" >&2; exit 2 ;;
    esac
done
campaign_file=$(realpath "$1")
out_arg=$2
shift 2
[ "${1:-}" = "--" ] && shift
array=${array:-1-$tasks}
auvpilot=${AUVPILOT:-$(command -v auvpilot || true)}
if [ -z "$auvpilot" ]; then
    echo "submit.sh: no auvpilot on PATH; set AUVPILOT=/path/to/auvpilot" >&2
    exit 2
fi
# Checks the campaign file here, before anything is queued: a typo fails now, not in N tasks.
"$auvpilot" campaign "$campaign_file" --check "$@"
mkdir -p "$out_arg"
out_dir=$(realpath "$out_arg")

export AUVPILOT="$auvpilot"
array_job=$(sbatch --parsable "${extra[@]}" \
    --array="$array" --cpus-per-task="$cpus" \
    --output="$out_dir/slurm-%A_%a.out" \
    --export=ALL,AUVPILOT_SHARD_COUNT="$tasks",AUVPILOT="$auvpilot" \
    "$here/campaign-array.sbatch" "$campaign_file" "$out_dir" "$@")
array_job=${array_job%%;*}
merge_job=$(sbatch --parsable "${extra[@]}" \
    --dependency=afterok:"$array_job" --kill-on-invalid-dep=yes \
    --output="$out_dir/slurm-merge-%j.out" \
    --export=ALL,AUVPILOT="$auvpilot" \
    "$here/merge.sbatch" "$out_dir")
merge_job=${merge_job%%;*}
cat >&2 <<TEXT
queued array job $array_job (shards $array of $tasks) and merge job $merge_job after it
  watch:    squeue -j $array_job,$merge_job
  missing:  $auvpilot campaign merge $out_dir --out $out_dir
  results:  $out_dir/summary.csv
TEXT
echo "$array_job $merge_job"
