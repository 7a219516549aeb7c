#!/bin/bash
# A cascade campaign as a Slurm array job: task K of N flies shard K/N, then merge the shards
#   sbatch deploy/campaign/campaign.sbatch                # 16 shards
#   sbatch --array=0-63 deploy/campaign/campaign.sbatch   # or as many as you like
#   cascade campaign merge results/* --out out/campaign   # when all are done
# CASCADE (the binary), CAMPAIGN (the campaign file), RESULTS (shared storage) and
# CAMPAIGN_ARGS (more options, e.g. "--runs 10000") come from the environment (sbatch passes it).
#SBATCH --job-name=cascade-campaign
#SBATCH --array=0-15
#SBATCH --cpus-per-task=2
#SBATCH --output=cascade-campaign-%A-%a.log
set -euo pipefail
: "${SLURM_ARRAY_TASK_ID:?not an array task: submit with sbatch}"
results="${RESULTS:-results}"
# shellcheck disable=SC2086 # CAMPAIGN_ARGS is a list of options
exec "${CASCADE:-cascade}" campaign --config "${CAMPAIGN:-configs/campaign.toml}" --no-plots \
  --shard "$SLURM_ARRAY_TASK_ID/$SLURM_ARRAY_TASK_COUNT" \
  --out "$results/$SLURM_ARRAY_TASK_ID" ${CAMPAIGN_ARGS:-}
