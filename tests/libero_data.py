"""A small HDF5 file in the layout of LIBERO's released demonstrations
(libero/scripts/create_dataset.py), for the loader and the end-to-end training test."""

from __future__ import annotations

import json

import h5py
import numpy as np

INSTRUCTION = "pick up the black bowl next to the ramekin and place it on the plate"


def write_libero_hdf5(path, demos: int = 2, steps: int = 24, size: int = 32) -> None:
    rng = np.random.default_rng(0)
    with h5py.File(path, "w") as file:
        data = file.create_group("data")
        data.attrs["problem_info"] = json.dumps(
            {"problem_name": "libero_tabletop_manipulation",
             "language_instruction": INSTRUCTION})
        data.attrs["env_args"] = json.dumps({"type": 1, "env_name": "Libero_Tabletop"})
        for i in range(demos):
            group = data.create_group(f"demo_{i}")
            obs = group.create_group("obs")
            ee = rng.normal(size=(steps, 6)).astype(np.float64)
            obs["ee_states"] = ee
            obs["ee_pos"], obs["ee_ori"] = ee[:, :3], ee[:, 3:]
            obs["gripper_states"] = rng.uniform(-0.04, 0.04, (steps, 2))
            obs["joint_states"] = rng.normal(size=(steps, 7))
            # a gradient, so a rotation is visible: row r has value r
            frame = np.repeat(np.arange(size, dtype=np.uint8)[:, None, None], size, axis=1)
            frame = np.repeat(frame, 3, axis=2)
            obs["agentview_rgb"] = np.repeat(frame[None], steps, axis=0)
            obs["eye_in_hand_rgb"] = np.repeat(frame[None], steps, axis=0)
            group["actions"] = rng.uniform(-1, 1, (steps, 7))
            group.attrs["num_samples"] = steps
