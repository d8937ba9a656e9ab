"""kill -9 atomicity with a real child process.

The child (this file run as a script) writes deterministic episodes, episode
``i`` being ``synthetic_episode(seed=i, 19 steps)``, and prints a line after
each step of its progress. The test SIGKILLs it, then checks that every
committed episode is intact and bit-equal to what was written, and that a new
writer cleans up and appends.
"""

from __future__ import annotations

import os
import queue
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest

from simreal import constants as C
from simreal.data import DatasetMeta, DatasetWriter, EpisodeDataset, synthetic_episode

NUM_STEPS = 19  # 20 frames per episode
META = DatasetMeta(world="sim", task="reach", env_id="simreal/Reach-sim-v0", gap={}, seeds={"env": 0}, policy="kill-test")


def expected_episode(i: int) -> dict[str, np.ndarray]:
    return synthetic_episode(i, NUM_STEPS)


def child_main(root: str, mode: str) -> None:
    """Write episodes forever. mode "mid": after 2 commits, open a 3rd, add 10 frames, announce, and wait."""
    with DatasetWriter(root, action_dim=3, meta=META) as writer:
        while True:
            i = writer.num_episodes
            ep = expected_episode(i)
            if mode == "mid" and i == 2:
                writer.begin_episode(seed=i)
                for t in range(10):
                    writer.add_frame(
                        image=ep[C.KEY_IMAGE][t], action=ep[C.KEY_ACTION][t], state=ep[C.KEY_STATE][t], reward=ep[C.KEY_REWARD][t],
                        is_first=t == 0, is_last=False, is_terminal=False, success=ep[C.KEY_SUCCESS][t], out_of_area=ep[C.KEY_OUT_OF_AREA][t],
                        ee_pos_true=ep[C.KEY_EE_POS_TRUE][t], cube_pos_true=ep[C.KEY_CUBE_POS_TRUE][t], goal_pos=ep[C.KEY_GOAL_POS][t],
                    )  # fmt: skip
                print("MID-EPISODE 2", flush=True)
                time.sleep(60)
            print(f"STARTED {i}", flush=True)
            writer.write_episode(ep, seed=i)
            print(f"COMMITTED {i}", flush=True)


class Child:
    """The child process plus a thread that forwards its stdout lines to a queue."""

    def __init__(self, root: Path, mode: str) -> None:
        env = dict(os.environ, OMP_NUM_THREADS="1", PYTHONUNBUFFERED="1")
        self.proc = subprocess.Popen([sys.executable, __file__, str(root), mode], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env)
        self.lines: queue.Queue[str] = queue.Queue()
        self.seen: list[str] = []
        threading.Thread(target=self._pump, daemon=True).start()

    def _pump(self) -> None:
        for line in self.proc.stdout:
            self.lines.put(line.strip())

    def wait_for(self, marker: str, timeout_s: float = 60.0) -> None:
        deadline = time.monotonic() + timeout_s
        while marker not in self.seen:
            remaining = deadline - time.monotonic()
            if remaining <= 0 or self.proc.poll() is not None and self.lines.empty():
                self.kill()
                raise AssertionError(f"child never printed {marker!r}; saw {self.seen[-5:]}, stderr: {self.proc.stderr.read()[-2000:]}")
            try:
                self.seen.append(self.lines.get(timeout=min(remaining, 0.5)))
            except queue.Empty:
                pass

    def kill(self) -> None:
        self.proc.send_signal(signal.SIGKILL)
        self.proc.wait(timeout=30)
        while not self.lines.empty():
            self.seen.append(self.lines.get())

    def last_committed(self) -> int:
        done = [int(s.split()[1]) for s in self.seen if s.startswith("COMMITTED")]
        return max(done, default=-1)


def check_dataset_after_kill(root: Path, at_least: int) -> int:
    """Every committed episode equals what the child wrote; a new writer cleans up and appends."""
    ds = EpisodeDataset.open(root)
    n = ds.num_episodes
    assert n >= at_least
    for i in range(n):
        got, want = ds.load_episode(i), expected_episode(i)
        for key, value in want.items():
            np.testing.assert_array_equal(got[key], value, err_msg=f"episode {i} {key}")
    np.testing.assert_array_equal(ds.episode_stats()["seed"], np.arange(n))
    with DatasetWriter(root, action_dim=3, meta=META) as writer:
        assert writer.num_episodes == n
        assert writer.write_episode(expected_episode(n), seed=n) == n
    leftovers = [p for p in root.rglob("*") if p.is_file() and ".tmp-" in p.name]
    assert not leftovers, leftovers
    files = sorted(p.name for p in (root / "data/chunk-000").iterdir())
    assert files == [f"file-{i:03d}.parquet" for i in range(n + 1)], "orphans of the killed commit were removed"
    ds.refresh()
    assert ds.num_episodes == n + 1
    for key, value in expected_episode(n).items():
        np.testing.assert_array_equal(ds.load_episode(n)[key], value)
    return n


def test_kill_mid_episode_keeps_committed_episodes(tmp_path):
    root = tmp_path / "ds"
    child = Child(root, "mid")
    child.wait_for("MID-EPISODE 2")
    child.kill()
    assert child.proc.returncode == -signal.SIGKILL
    assert check_dataset_after_kill(root, at_least=2) == 2


@pytest.mark.parametrize("delay_s", [0.0, 0.013, 0.037])
def test_kill_at_arbitrary_moments_of_a_write_loop(tmp_path, delay_s):
    """SIGKILL lands wherever the loop is: encoding, writing temp files, replacing, rewriting the index."""
    root = tmp_path / "ds"
    child = Child(root, "loop")
    child.wait_for("COMMITTED 1")
    time.sleep(delay_s)
    child.kill()
    assert child.proc.returncode == -signal.SIGKILL
    check_dataset_after_kill(root, at_least=child.last_committed() + 1)


if __name__ == "__main__":
    child_main(sys.argv[1], sys.argv[2])
