#!/usr/bin/env bash
# Train on vrimit's exports with the tools people train with, as their users would: LeRobot's ACT and
# Diffusion policies (lerobot-train) and robomimic's dataset check and BC training, a few CPU steps each.
# By hand only, never in CI: it builds a Python 3.12 venv from PyPI (LeRobot 0.7.1 needs Python >= 3.12
# and brings its own torch, < 2.16; robomimic 0.3.0 goes into the same venv with --no-deps).
#
#   scripts/train_with_other_tools.sh STORE [WORKDIR]      (STORE: a vrimit demo store, e.g. runs/demos-reach.zarr)
#
# Environment: PY312 (default: pyenv's 3.12.1), VRIMIT (default: `python3 -m vrimit_tui`), STEPS (default 5).
set -euo pipefail
store=${1:?usage: $0 STORE [WORKDIR]}
work=${2:-/tmp/vrimit-other-tools}
py312=${PY312:-$(pyenv root 2>/dev/null || echo "$HOME/.pyenv")/versions/3.12.1/bin/python}
vrimit=${VRIMIT:-python3 -m vrimit_tui}
steps=${STEPS:-5}
venv=$work/venv
mkdir -p "$work"

$vrimit demos export --store "$store" --to "$work/lerobot" --format lerobot --overwrite
$vrimit demos export --store "$store" --to "$work/demos.hdf5" --format robomimic --overwrite

if [ ! -x "$venv/bin/lerobot-train" ]; then
    "$py312" -m venv "$venv"
    "$venv/bin/pip" install lerobot==0.7.1
    "$venv/bin/pip" install --no-deps robomimic==0.3.0
    "$venv/bin/pip" install h5py tensorboardX termcolor psutil matplotlib
fi

export HF_HUB_OFFLINE=1 WANDB_MODE=disabled
for policy in act diffusion; do
    echo "== lerobot-train --policy.type=$policy ($steps steps, CPU)"
    rm -rf "$work/lerobot-$policy"
    "$venv/bin/lerobot-train" --dataset.repo_id=vrimit/export --dataset.root="$work/lerobot" \
        --policy.type="$policy" --policy.device=cpu --policy.push_to_hub=false --steps="$steps" --batch_size=4 \
        --num_workers=0 --log_freq=1 --save_checkpoint=false --eval_freq=0 --wandb.enable=false \
        --output_dir="$work/lerobot-$policy"
done

echo "== robomimic get_dataset_info.py"
"$venv/bin/python" -m robomimic.scripts.get_dataset_info --dataset "$work/demos.hdf5"

echo "== robomimic BC ($steps steps, CPU)"
rm -rf "$work/robomimic-bc"
"$venv/bin/python" - "$work" "$steps" <<'PY'
import json
import sys

from robomimic.config import config_factory

work, steps = sys.argv[1], int(sys.argv[2])
config = config_factory("bc")
with config.values_unlocked():
    config.experiment.name = "vrimit-bc"
    config.experiment.validate = False
    config.experiment.rollout.enabled = False
    config.experiment.save.enabled = False
    config.experiment.logging.log_tb = False
    config.experiment.epoch_every_n_steps = steps
    config.train.data = f"{work}/demos.hdf5"
    config.train.output_dir = f"{work}/robomimic-bc"
    config.train.num_epochs = 2
    config.train.batch_size = 8
    config.train.cuda = False
    config.train.hdf5_cache_mode = "all"
    config.observation.modalities.obs.low_dim = ["q", "target"]
with open(f"{work}/robomimic-bc.json", "w") as f:
    json.dump(json.loads(config.dump()), f, indent=1)
PY
"$venv/bin/python" -m robomimic.scripts.train --config "$work/robomimic-bc.json"
