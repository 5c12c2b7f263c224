#!/usr/bin/env bash
# Train on vrimit's exports with the tools people train with, as their users would: LeRobot's ACT and
# Diffusion policies (lerobot-train) and robomimic's dataset check, train/valid split and BC training
# (its own train.py), a few CPU steps each, then the BC policy's output mapped back to joint angles.
# By hand only, never in CI: it builds a Python 3.12 venv from PyPI. LeRobot 0.7.1 needs Python >= 3.12
# and brings its own torch (< 2.16) and torchvision; robomimic 0.3.0 goes into the same venv with
# --no-deps, because it imports torchvision, and PyPI's torchvision (a CUDA build linking libtorch_cuda)
# does not load over the CPU-only torch 2.13.0 vrimit pins. CUDA builds run on a CPU-only machine.
#
#   scripts/train_with_other_tools.sh STORE [WORKDIR]      (STORE: a vrimit demo store, e.g. runs/demos-reach.zarr)
#
# Environment: PY312 (default: pyenv's 3.12.1), VENV (default: WORKDIR/venv; an existing one is reused,
# missing packages added), VRIMIT (default: `python3 -m vrimit_tui`), STEPS (LeRobot steps, default 5),
# EPOCHS (robomimic BC epochs of 10 steps, default 3), NICE (default 5).
set -euo pipefail
store=${1:?usage: $0 STORE [WORKDIR]}
work=${2:-/tmp/vrimit-other-tools}
py312=${PY312:-$(pyenv root 2>/dev/null || echo "$HOME/.pyenv")/versions/3.12.1/bin/python}
vrimit=${VRIMIT:-python3 -m vrimit_tui}
steps=${STEPS:-5}
epochs=${EPOCHS:-3}
venv=${VENV:-$work/venv}
run="nice -n ${NICE:-5}"
mkdir -p "$work"

$vrimit demos export --store "$store" --to "$work/lerobot" --format lerobot --overwrite
$vrimit demos export --store "$store" --to "$work/demos.hdf5" --format robomimic --overwrite

[ -x "$venv/bin/python" ] || "$py312" -m venv "$venv"
if ! "$venv/bin/python" -c "import lerobot, datasets, accelerate, diffusers" 2>/dev/null; then
    "$venv/bin/pip" install "lerobot[dataset,training,diffusion]==0.7.1"  # datasets, accelerate, diffusers
fi
if ! "$venv/bin/python" -c "import robomimic, six, h5py, tensorboardX, matplotlib, imageio, termcolor, psutil" 2>/dev/null; then
    "$venv/bin/pip" install --no-deps robomimic==0.3.0
    # What robomimic's train.py imports (its tensorboard, egl_probe and imageio-ffmpeg pins are not needed here).
    "$venv/bin/pip" install six h5py tensorboardX matplotlib imageio termcolor psutil
fi

export HF_HUB_OFFLINE=1 WANDB_MODE=disabled
for policy in act diffusion; do
    echo "== lerobot-train --policy.type=$policy ($steps steps, CPU)"
    rm -rf "$work/lerobot-$policy"
    $run "$venv/bin/lerobot-train" --dataset.repo_id=vrimit/export --dataset.root="$work/lerobot" \
        --policy.type="$policy" --policy.device=cpu --policy.push_to_hub=false --steps="$steps" --batch_size=4 \
        --num_workers=0 --log_freq=1 --save_checkpoint=false \
        --output_dir="$work/lerobot-$policy"
done

echo "== robomimic get_dataset_info.py"
$run "$venv/bin/python" -m robomimic.scripts.get_dataset_info --dataset "$work/demos.hdf5"

echo "== robomimic split_train_val.py (on a copy: it writes the train/valid masks into the file)"
cp "$work/demos.hdf5" "$work/demos-split.hdf5"
$run "$venv/bin/python" -m robomimic.scripts.split_train_val --dataset "$work/demos-split.hdf5" --ratio 0.34

echo "== robomimic BC ($epochs epochs of 10 steps, validation on the valid mask, CPU)"
rm -rf "$work/robomimic-bc"
"$venv/bin/python" - "$work" "$epochs" <<'PY'
import json
import sys

import h5py
from robomimic.config import config_factory

work, epochs = sys.argv[1], int(sys.argv[2])
with h5py.File(f"{work}/demos.hdf5") as f:  # every low-dim key but "state", their concatenation
    obs_keys = [key for key in f["data/demo_0/obs"] if key != "state"]
config = config_factory("bc")
with config.values_unlocked():
    config.experiment.name = "vrimit-bc"
    config.experiment.validate = True
    config.experiment.rollout.enabled = False  # no gym environment "vrimit-<task>": vrimit eval rolls out
    config.experiment.save.enabled = True
    config.experiment.save.every_n_epochs = epochs
    config.experiment.logging.log_tb = False
    config.experiment.epoch_every_n_steps = 10
    config.experiment.validation_epoch_every_n_steps = 5
    config.train.data = f"{work}/demos-split.hdf5"
    config.train.hdf5_filter_key = "train"
    config.train.hdf5_validation_filter_key = "valid"
    config.train.output_dir = f"{work}/robomimic-bc"
    config.train.num_epochs = epochs
    config.train.batch_size = 8
    config.train.cuda = False
    config.train.hdf5_cache_mode = "all"
    config.observation.modalities.obs.low_dim = obs_keys
with open(f"{work}/robomimic-bc.json", "w") as f:
    json.dump(json.loads(config.dump()), f, indent=1)
PY
$run "$venv/bin/python" -m robomimic.scripts.train --config "$work/robomimic-bc.json"

echo "== robomimic BC policy on a validation demo: scaled output, and joint angles (x action_scale + action_offset)"
$run "$venv/bin/python" - "$work" <<'PY'
import glob
import sys

import h5py
import numpy as np
import robomimic.utils.file_utils as FileUtils

work = sys.argv[1]
ckpt = sorted(glob.glob(f"{work}/robomimic-bc/vrimit-bc/*/models/*.pth"))[-1]
policy, _ = FileUtils.policy_from_checkpoint(ckpt_path=ckpt, device="cpu")
policy.start_episode()
with h5py.File(f"{work}/demos-split.hdf5") as f:
    scale, offset = f["data"].attrs["action_scale"], f["data"].attrs["action_offset"]
    demo = f["data"][f["mask/valid"][0].decode()]
    for t in (0, len(demo["actions"]) - 1):
        action = policy(ob={key: demo["obs"][key][t] for key in demo["obs"] if key != "state"})
        print(f"t={t} policy {np.round(action, 3)}")
        print(f"    joints+gripper {np.round(action * scale + offset, 3)}")
        print(f"    demo's         {np.round(demo['actions'][t] * scale + offset, 3)}")
PY
