"""The datasets one dashboard serves: discovery, opening, pairing, per-episode stats, filter and sort.

Security model. The catalog is built once, at start-up, from the paths named
on the command line. Clients select datasets and episodes by *index into
this list*; nothing a client sends is ever turned into a path. The only
paths opened after start-up are episode files of catalogued datasets (via
:class:`~simreal.data.EpisodeDataset`), and a pair's partner is shown only
when it is itself one of the catalogued datasets.

Errors. A path that cannot be opened becomes a :class:`DatasetEntry` whose
``error`` is a one-line message naming the path and the reason; it is listed
like any other dataset so the page can show it, and the others keep working.
"""

from __future__ import annotations

import dataclasses
import logging
import threading
from collections import OrderedDict
from collections.abc import Sequence
from concurrent.futures import Future
from pathlib import Path
from typing import Literal

import numpy as np

from simreal.data import DatasetError, EpisodeDataset
from simreal.tasks import TaskSpec, get_task

log = logging.getLogger(__name__)


def describe_exception(exc: BaseException) -> str:
    """``"TypeName: first line of message"``, for embedding an exception in a one-line message."""
    lines = str(exc).strip().splitlines()
    return f"{type(exc).__name__}: {lines[0]}" if lines else type(exc).__name__

MAX_DISCOVERY_DEPTH = 4
"""How many directory levels below a named path are searched for datasets (``DIR/pairs/<condition>/sim`` is 3)."""

PAIR_ROLES = ("sim", "real")

SortKey = Literal["index", "return", "length"]
SORT_KEYS: tuple[SortKey, ...] = ("index", "return", "length")


# ----------------------------------------------------------------------------- entries


@dataclasses.dataclass(frozen=True)
class PairLink:
    """How a dataset of a sim/real pair (``meta.extra["pair"]``) links to its partner.

    Episode ``i`` of one pairs with episode ``i`` of the other (``episode_map``
    ``"identity"``, the only map the dashboard understands).
    """

    role: str
    """``"sim"`` or ``"real"``: which world this dataset is."""
    condition: str
    """The gap condition of the pair, e.g. ``"default"``."""
    partner_path: Path
    """The partner's directory, resolved against this dataset's root."""
    partner_index: int | None = None
    """The partner's index in the catalog; None when it is not served (see ``problem``)."""
    problem: str | None = None
    """Why the pair cannot be shown side by side, or None when it can."""


@dataclasses.dataclass
class DatasetEntry:
    """One dataset as the dashboard lists it: either readable (``dataset`` set) or not (``error`` set)."""

    index: int
    path: Path
    """The dataset directory (absolute)."""
    name: str
    """Short display name: the path relative to the named directory it was found under."""
    dataset: EpisodeDataset | None = None
    error: str | None = None
    """One-line reason the dataset cannot be shown, naming the path; None when readable."""
    stats: dict[str, np.ndarray] | None = None
    """:meth:`EpisodeDataset.episode_stats` (one entry per episode)."""
    task: TaskSpec | None = None
    """The task named in the metadata, or None when it is unknown (no workspace box then)."""
    task_problem: str | None = None
    pair: PairLink | None = None

    @property
    def readable(self) -> bool:
        return self.dataset is not None

    @property
    def num_episodes(self) -> int:
        return 0 if self.dataset is None else self.dataset.num_episodes

    @property
    def label(self) -> str:
        """The picker label: index, name, world / task, episode count, pair role."""
        if self.dataset is None:
            return f"{self.index}: {self.name} (unreadable)"
        m = self.dataset.meta
        pair = f", pair {self.pair.condition}/{self.pair.role}" if self.pair else ""
        return f"{self.index}: {self.name} ({m.world}/{m.task}, {self.num_episodes} ep{pair})"


# ----------------------------------------------------------------------------- discovery


def _is_dataset_dir(path: Path) -> bool:
    """A directory with a ``meta/`` folder is treated as a dataset (a broken one then surfaces as an error)."""
    return (path / "meta").is_dir()


def find_datasets(root: Path, max_depth: int = MAX_DISCOVERY_DEPTH) -> list[Path]:
    """Dataset directories at or below ``root``, sorted; a dataset's own subfolders are not searched.

    Symbolic links to directories are not followed, so discovery never leaves
    the tree that was named on the command line.
    """
    if _is_dataset_dir(root):
        return [root]
    found: list[Path] = []
    frontier = [(root, 0)]
    while frontier:
        directory, depth = frontier.pop()
        if depth >= max_depth:
            continue
        try:
            children = sorted(p for p in directory.iterdir() if p.is_dir() and not p.is_symlink())
        except OSError as exc:
            log.warning("%s: cannot list directory (%s)", directory, describe_exception(exc))
            continue
        for child in children:
            if _is_dataset_dir(child):
                found.append(child)
            else:
                frontier.append((child, depth + 1))
    return sorted(found)


def _open_entry(index: int, path: Path, name: str) -> DatasetEntry:
    """Open one dataset; any failure becomes the entry's one-line ``error``."""
    entry = DatasetEntry(index=index, path=path, name=name)
    try:
        ds = EpisodeDataset.open(path)
        stats = ds.episode_stats()
    except DatasetError as exc:  # the dataset layer's own message already names the file
        entry.error = str(exc)
        return entry
    except Exception as exc:  # noqa: BLE001 - error boundary: whatever a damaged directory raises, list it, keep serving
        entry.error = f"{path}: cannot open dataset ({describe_exception(exc)})"
        return entry
    entry.dataset, entry.stats = ds, stats
    try:
        entry.task = get_task(ds.meta.task)
    except ValueError as exc:
        entry.task_problem = f"{path}: {exc}"
    return entry


def _parse_pair(entry: DatasetEntry) -> PairLink | None:
    """Read ``meta.extra["pair"]``; a malformed block becomes a PairLink with a ``problem``."""
    assert entry.dataset is not None
    block = entry.dataset.meta.extra.get("pair")
    if block is None:
        return None
    where = f"{entry.path}: meta.extra['pair']"
    if not isinstance(block, dict):
        return PairLink(role="?", condition="?", partner_path=entry.path, problem=f"{where} is not an object")
    role, partner, condition = block.get("role"), block.get("partner"), str(block.get("condition", "?"))
    episode_map = block.get("episode_map", "identity")
    if role not in PAIR_ROLES:
        return PairLink(role=str(role), condition=condition, partner_path=entry.path, problem=f"{where}: role {role!r}, expected one of {PAIR_ROLES}")
    if not isinstance(partner, str) or not partner:
        return PairLink(role=role, condition=condition, partner_path=entry.path, problem=f"{where}: partner {partner!r}, expected a relative path")
    partner_path = (entry.path / partner).resolve()
    if episode_map != "identity":
        return PairLink(role=role, condition=condition, partner_path=partner_path, problem=f"{where}: episode_map {episode_map!r}, only 'identity' is supported")
    return PairLink(role=role, condition=condition, partner_path=partner_path)


class Catalog:
    """Every dataset the dashboard serves, fixed at construction. Thread-safe to read."""

    def __init__(self, paths: Sequence[str | Path], episode_cache_size: int = 16) -> None:
        """Discover and open the datasets at or below each of ``paths``.

        A named path that is itself a dataset is listed under its own name;
        datasets found below a named directory are listed by their path
        relative to it. A named path with no dataset is listed as an error.
        """
        self.entries: list[DatasetEntry] = []
        seen: set[Path] = set()
        for named in paths:
            named = Path(named)
            root = named.resolve()
            if not root.exists():
                self._add_error(root, str(named), f"{named}: no such file or directory")
                continue
            if not root.is_dir():
                self._add_error(root, str(named), f"{named}: not a directory (expected a dataset directory or a folder of datasets)")
                continue
            found = find_datasets(root)
            if not found:
                self._add_error(root, str(named), f"{named}: no dataset found (no meta/ folder within {MAX_DISCOVERY_DEPTH} levels)")
                continue
            for path in found:
                if path in seen:
                    continue
                seen.add(path)
                name = str(named) if path == root else str(Path(named) / path.relative_to(root))
                self.entries.append(_open_entry(len(self.entries), path, name))
        self._link_pairs()
        self.episodes = EpisodeCache(self, episode_cache_size)
        for e in self.entries:
            if e.error:
                log.warning("%s", e.error)

    def _add_error(self, path: Path, name: str, error: str) -> None:
        self.entries.append(DatasetEntry(index=len(self.entries), path=path, name=name, error=error))

    def _link_pairs(self) -> None:
        """Resolve each pair's partner to a served entry; a partner that is not served is a ``problem``, never opened."""
        readable = [e for e in self.entries if e.readable]
        links = {e.index: _parse_pair(e) for e in readable}
        by_path = {e.path: e for e in readable}
        for entry in readable:
            link = links[entry.index]
            if link is None or link.problem:
                entry.pair = link
                continue
            partner = by_path.get(link.partner_path)
            partner_link = links.get(partner.index) if partner is not None else None
            problem = None
            if partner is None:
                problem = f"{entry.path}: pair partner {link.partner_path} is not among the served datasets; name it with --data to see the pair"
            elif partner_link is not None and partner_link.role == link.role:
                problem = f"{entry.path}: pair partner {partner.path} has the same role {link.role!r}"
            entry.pair = dataclasses.replace(link, partner_index=None if problem or partner is None else partner.index, problem=problem)

    # ------------------------------------------------------------------ lookup

    def __len__(self) -> int:
        return len(self.entries)

    def labels(self) -> list[str]:
        """Picker labels of every dataset, readable or not, in index order."""
        return [e.label for e in self.entries]

    def entry(self, index: int) -> DatasetEntry:
        """The dataset at ``index`` (IndexError when out of range)."""
        if not 0 <= index < len(self.entries):
            raise IndexError(f"dataset index: expected 0 <= i < {len(self.entries)}, got {index}")
        return self.entries[index]

    def first_readable(self) -> int | None:
        """Index of the first readable dataset, or None when there is none."""
        return next((e.index for e in self.entries if e.readable), None)

    def errors(self) -> list[str]:
        """One line per unreadable dataset."""
        return [e.error for e in self.entries if e.error]

    def partner(self, entry: DatasetEntry) -> DatasetEntry | None:
        """The served partner of a paired dataset, or None."""
        if entry.pair is None or entry.pair.partner_index is None:
            return None
        return self.entries[entry.pair.partner_index]


# ----------------------------------------------------------------------------- filter and sort


@dataclasses.dataclass(frozen=True)
class EpisodeFilter:
    """Which episodes the episode picker lists, and in which order."""

    success_only: bool = False
    """Only episodes with a successful frame."""
    out_of_area_only: bool = False
    """Only episodes that left the motion area."""
    min_return: float | None = None
    """Only episodes whose return (sum of rewards) is at least this; None for no bound."""
    sort_by: SortKey = "index"
    """``"index"`` ascending, or ``"return"`` / ``"length"`` descending (best and longest first)."""

    def __post_init__(self) -> None:
        if self.sort_by not in SORT_KEYS:
            raise ValueError(f"sort_by: expected one of {SORT_KEYS}, got {self.sort_by!r}")


def select_episodes(stats: dict[str, np.ndarray], flt: EpisodeFilter) -> list[int]:
    """Episode indices that pass ``flt``, in its sort order (ties broken by index)."""
    idx = np.asarray(stats["episode_index"], np.int64)
    keep = np.ones(len(idx), bool)
    if flt.success_only:
        keep &= np.asarray(stats["success"], bool)
    if flt.out_of_area_only:
        keep &= np.asarray(stats["out_of_area"], bool)
    if flt.min_return is not None:
        keep &= np.asarray(stats["return"], np.float64) >= flt.min_return
    rows = np.flatnonzero(keep)
    if flt.sort_by != "index":
        key = np.asarray(stats[flt.sort_by], np.float64)[rows]
        rows = rows[np.lexsort((idx[rows], -key))]  # descending key, then ascending index
    return [int(idx[r]) for r in rows]


def episode_label(stats: dict[str, np.ndarray], episode_index: int) -> str:
    """Picker label of one episode with its stats, e.g. ``"#3  R=12.40  len=41  success"``."""
    row = int(np.flatnonzero(stats["episode_index"] == episode_index)[0])
    flags = []
    if stats["success"][row]:
        flags.append("success")
    if stats["out_of_area"][row]:
        flags.append("out-of-area")
    tail = ("  " + " ".join(flags)) if flags else ""
    return f"#{episode_index}  R={float(stats['return'][row]):.2f}  len={int(stats['length'][row])}{tail}"


# ----------------------------------------------------------------------------- episode cache


class EpisodeCache:
    """A bounded LRU of decoded episodes shared by all clients.

    Ten clients looking at the same episode decode its video once. A failed
    load is not cached (the next request retries and reports again).
    """

    def __init__(self, catalog: Catalog, max_items: int) -> None:
        if max_items < 1:
            raise ValueError(f"episode_cache_size: expected >= 1, got {max_items}")
        self._catalog = catalog
        self._max_items = max_items
        self._lock = threading.Lock()
        self._items: OrderedDict[tuple[int, int], Future[dict[str, np.ndarray]]] = OrderedDict()
        self.loads = 0
        """Episodes decoded so far (for tests and diagnostics)."""

    def get(self, dataset_index: int, episode_index: int) -> dict[str, np.ndarray]:
        """The arrays of one episode (see :meth:`EpisodeDataset.load_episode`); raises what loading raises."""
        entry = self._catalog.entry(dataset_index)
        if entry.dataset is None:
            raise DatasetError(entry.path, entry.error or "dataset is unreadable")
        if not 0 <= episode_index < entry.num_episodes:
            raise IndexError(f"{entry.path}: episode {episode_index} out of range 0..{entry.num_episodes - 1}")
        key = (dataset_index, episode_index)
        with self._lock:
            fut = self._items.get(key)
            owner = fut is None
            if fut is None:
                fut = Future()
                self._items[key] = fut
            self._items.move_to_end(key)
            while len(self._items) > self._max_items:
                oldest = next(iter(self._items))
                if oldest == key:
                    break
                self._items.pop(oldest)
        if owner:
            try:
                arrays = _load(entry, episode_index)
            except BaseException as exc:
                with self._lock:
                    if self._items.get(key) is fut:
                        self._items.pop(key)
                fut.set_exception(exc)
                raise
            self.loads += 1
            fut.set_result(arrays)
        return fut.result()


def _load(entry: DatasetEntry, episode_index: int) -> dict[str, np.ndarray]:
    assert entry.dataset is not None
    return entry.dataset.load_episode(episode_index)
