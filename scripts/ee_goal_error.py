"""Where a recorded policy leaves the end effector: final EE-goal distance and the mean final EE position.

    python3 scripts/ee_goal_error.py DATASET_DIR [--last-frames K]

DATASET_DIR is a simreal dataset, e.g. written by ``simreal evaluate --record``.
Prints, over the episodes, the distance (mm) at the first frame, the median of
the last K frames, the closest approach, and the mean and std of the final EE
position next to the goal position: a systematic offset (a bias along one
axis) looks different from scatter around the goal.
"""

from __future__ import annotations

import argparse
import pathlib

import numpy as np

from simreal.data import EpisodeDataset


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("dataset", type=pathlib.Path)
    parser.add_argument("--last-frames", type=int, default=50, help="frames at the end whose median distance is shown")
    args = parser.parse_args()
    dataset = EpisodeDataset.open(args.dataset)
    start, tail, closest, final_ee, goals = [], [], [], [], []
    for episode in dataset.iter_episodes(keys=("ee_pos_true", "goal_pos")):
        ee, goal = np.asarray(episode["ee_pos_true"], float), np.asarray(episode["goal_pos"], float)
        dist_mm = 1000.0 * np.linalg.norm(ee - goal, axis=1)
        start.append(dist_mm[0])
        tail.append(np.median(dist_mm[-args.last_frames:]))
        closest.append(dist_mm.min())
        final_ee.append(ee[-1])
        goals.append(goal[-1])
    if not start:
        raise SystemExit(f"{args.dataset}: no episodes")
    final_ee, goals = np.array(final_ee), np.array(goals)
    print(f"{len(start)} episodes of {args.dataset}")
    print(f"EE-goal distance, median over episodes: start {np.median(start):.1f} mm, "
          f"last {args.last_frames} frames {np.median(tail):.1f} mm, closest {np.median(closest):.1f} mm")
    print(f"final EE mean {np.round(final_ee.mean(0), 3).tolist()} m, std {np.round(final_ee.std(0), 3).tolist()} m; "
          f"goal mean {np.round(goals.mean(0), 3).tolist()} m")


if __name__ == "__main__":
    main()
