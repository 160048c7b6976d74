#!/bin/bash
# vis-annotate over KITTI raw on 16 GPU nodes: a SLURM job array, one task per shard.
#
#   sbatch docs/jobs/annotate.sbatch
#
# Every task lists the whole input and computes the same assignment of sequences to shards, by
# frame count (longest first, to the least loaded shard), so the tasks need not talk to each
# other: task K = SLURM_ARRAY_TASK_ID - SLURM_ARRAY_TASK_MIN of N = SLURM_ARRAY_TASK_COUNT takes
# its share (the array must have step 1). OUT must be on a file system every node mounts; the
# last task to finish writes the dataset files (youtube_vis.json, train.txt/val.txt, manifest.json).
#
# Afterwards:  vis-annotate status --output /shared/kitti_vis
# Rerun one shard alone with --shard K/16 (an array of one task would be a run of one shard,
# which takes every pending sequence). A task that died on another node leaves its sequence's
# lock (.state/<seq>/lock.json names host and pid): delete it once that task is gone.
#SBATCH --job-name=vis-annotate
#SBATCH --array=0-15
#SBATCH --nodes=1
#SBATCH --ntasks=1
#SBATCH --cpus-per-task=8
#SBATCH --gres=gpu:1
#SBATCH --mem=32G
#SBATCH --time=08:00:00
#SBATCH --output=vis-annotate-%A_%a.log

set -euo pipefail
source "$HOME/vis-annotate/.venv/bin/activate"   # where `make install` put the project

vis-annotate run --dataset kitti --input /shared/KITTI_RAW --output /shared/kitti_vis \
    --tau 0.5 --device cuda --precision fp16 --batch-size 8
