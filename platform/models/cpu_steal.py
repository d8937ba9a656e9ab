"""How much CPU time the hypervisor took from this virtual machine ("steal" in Linux's ``/proc/stat``).

On a shared VM the host can run other guests on this machine's cores while our process wants them. The guest
sees that as steal time: wall clock passes, our threads make no progress. On the 2-core Firecracker VM of
2026-12-18 an update that takes 0.50 s took 3.8 s in a block of 5 during which 57% of the CPU time was stolen
(and 0 major page faults), so a training run's updates per hour, and a benchmark's seconds, depend on the
neighbours. The training loop logs ``time/steal_frac`` per episode and benchmarks/train.py prints it per preset,
so that a slow run or figure can be told apart from slow code.
"""

from __future__ import annotations

from pathlib import Path

PROC_STAT = Path("/proc/stat")


def parse_cpu_times(text: str) -> tuple[int, int]:
    """``(steal, total)`` clock ticks of all CPUs from the text of ``/proc/stat`` (its first, aggregate line).

    total = user + nice + system + idle + iowait + irq + softirq + steal (guest time is already inside user and
    nice, so it is not added again). Raises ValueError if the first line is not ``cpu`` with at least 8 counters.
    """
    fields = text.split("\n", 1)[0].split()
    if len(fields) < 9 or fields[0] != "cpu" or not all(f.isdigit() for f in fields[1:9]):
        raise ValueError(f"/proc/stat: expected a first line 'cpu user nice system idle iowait irq softirq steal ...', "
                         f"got {' '.join(fields[:10])!r}")
    ticks = [int(f) for f in fields[1:9]]
    return ticks[7], sum(ticks)


def read_cpu_times(path: Path = PROC_STAT) -> tuple[int, int] | None:
    """:func:`parse_cpu_times` of ``path``; None where it does not exist (not Linux)."""
    try:
        text = path.read_text()
    except FileNotFoundError:
        return None
    return parse_cpu_times(text)


class StealMeter:
    """The share of all CPU time that was stolen between consecutive :meth:`lap` calls (None off Linux)."""

    def __init__(self, path: Path = PROC_STAT):
        self.path = path
        self._last = read_cpu_times(path)

    def lap(self) -> float | None:
        now = read_cpu_times(self.path)
        last, self._last = self._last, now
        if now is None or last is None:
            return None
        total = now[1] - last[1]
        return (now[0] - last[0]) / total if total > 0 else 0.0
