"""The dashboard app: a viser server, one :class:`ClientSession` per browser tab, and a playback clock.

Each tab that connects gets its own GUI (``client.gui``), its own 3-D scene
(``client.scene``) and its own state (dataset, episode, frame, playing,
speed), so two people scrubbing the same server never move each other's
timeline. The datasets are read once at start-up into a shared
:class:`~simreal.dashboard._catalog.Catalog`; decoded episodes are shared
through its LRU cache.

Error boundary. Every GUI callback of a session runs through
:meth:`ClientSession._guarded`. Expected problems with files
(:class:`~simreal.data.DatasetError`, whose message names the file) are
shown in that tab's page. Anything else is a bug, but it is still caught
there (``except Exception``): viser runs callbacks in a thread pool that
would otherwise print the traceback to the server's stderr and leave the
page silently stuck; instead it is logged with its traceback and the page
says what failed. The server keeps serving either way.
"""

from __future__ import annotations

import logging
import socket
import threading
import time
from collections.abc import Callable
from typing import Any

import viser

from simreal.data import DatasetError

from simreal.dashboard._args import DashboardArgs
from simreal.dashboard._catalog import Catalog, describe_exception, episode_label, select_episodes
from simreal.dashboard._episode import EpisodeView, build_view
from simreal.dashboard._panels import NO_EPISODE, PAUSE, PLAY, STEP_BACK, STEP_FWD, ClientPanels
from simreal.dashboard._scene import ClientScene, RobotModels

log = logging.getLogger(__name__)

PLAYBACK_TICK_S = 0.05
"""Period of the playback clock; at high speed several frames pass per tick (frames are skipped, time is not)."""
INITIAL_CAMERA_POSITION_M = (1.3, -0.9, 0.75)
INITIAL_CAMERA_LOOK_AT_M = (0.45, 0.0, 0.15)


def check_bindable(host: str) -> None:
    """Raise ValueError naming ``host`` when no socket can be bound to it.

    viser's server thread retries taken ports and gives up silently on an
    address it cannot bind, which would leave the caller waiting forever; so
    the host is tried here first (on an ephemeral port).
    """
    try:
        infos = socket.getaddrinfo(host, 0, type=socket.SOCK_STREAM, flags=socket.AI_PASSIVE)
    except socket.gaierror as exc:
        raise ValueError(f"host: cannot resolve {host!r} ({exc.strerror})") from None
    family, kind, proto, _, addr = infos[0]
    with socket.socket(family, kind, proto) as sock:
        try:
            sock.bind(addr)
        except OSError as exc:
            raise ValueError(f"host: cannot listen on {host!r} ({exc.strerror}); expected an address of this machine, e.g. 127.0.0.1") from None


class ClientSession:
    """One browser tab: its widgets, its 3-D scene and its place in time.

    Every callback takes :attr:`lock` (re-entrant: viser calls a widget's
    callbacks synchronously when the server assigns its value), so GUI
    events and the playback clock never interleave inside one session.
    """

    def __init__(self, app: DashboardApp, client: viser.ClientHandle) -> None:
        self.app = app
        self.client = client
        self.client_id: int = client.client_id
        self.lock = threading.RLock()
        self.closed = False
        self.dataset_index: int | None = None
        self.episode_index: int | None = None
        self.view: EpisodeView | None = None
        self.frame = 0
        """The timeline frame this tab shows."""
        self.playing = False
        self.frames_shown = 0
        """How many frames have been rendered for this tab (diagnostics and tests)."""
        self.problems: list[str] = []
        """Every problem message shown in this tab's page, oldest first."""
        self._play_accum = 0.0
        self._rendered: tuple[int, int, int] | None = None  # (id(view), frame, view generation) last drawn
        self._generation = 0
        self._episode_options: dict[str, int] = {}
        catalog = app.catalog
        self._dataset_options = {label: i for i, label in enumerate(catalog.labels())}
        with self.lock:  # callbacks fired before construction ends wait here
            self.panels = ClientPanels(client, catalog.labels(), catalog.errors())
            self.scene = ClientScene(client, app.models, shadows=app.args.shadows)
            p = self.panels
            p.dataset.on_update(lambda _: self._guarded("select dataset", self._on_dataset))
            for w in (p.success_only, p.out_of_area_only, p.use_min_return, p.min_return, p.sort_by):
                w.on_update(lambda _: self._guarded("filter episodes", self._refresh_episodes))
            p.episode.on_update(lambda _: self._guarded("select episode", self._on_episode))
            p.frame.on_update(lambda _: self._guarded("move to frame", self._on_slider))
            p.transport.on_click(lambda event: self._guarded("playback", self._on_transport, event.target.value))
            first = catalog.first_readable()
            if first is not None:
                p.dataset.value = catalog.labels()[first]
            self._guarded("open dataset", self._on_dataset)

    # ------------------------------------------------------------------ error boundary

    def _guarded(self, what: str, fn: Callable[..., Any], *args: Any) -> None:
        """Run one GUI action under the session lock; problems go to the page (see the module docstring)."""
        with self.lock:
            if self.closed:
                return
            try:
                fn(*args)
            except DatasetError as exc:  # a bad file: its message names it
                self._report(str(exc))
            except Exception as exc:  # noqa: BLE001 - page-level error boundary, see module docstring
                where = self._where()
                log.exception("dashboard client %s: %s: %s failed", self.client_id, where, what)
                self._report(f"{where}: {what} failed ({describe_exception(exc)})")

    def _where(self) -> str:
        """The selected dataset's path (and episode), for messages; "dashboard" before any is selected."""
        if self.dataset_index is None:
            return "dashboard"
        path = str(self.app.catalog.entry(self.dataset_index).path)
        return path if self.episode_index is None else f"{path} episode {self.episode_index}"

    def _report(self, message: str) -> None:
        self.problems.append(message)
        try:
            self.panels.show_status(message)
        except Exception:  # noqa: BLE001 - the tab may be gone mid-report; the log has the message
            log.warning("dashboard client %s: could not show problem in page: %s", self.client_id, message)

    # ------------------------------------------------------------------ dataset and episode

    def _on_dataset(self) -> None:
        index = self._dataset_options.get(self.panels.dataset.value)
        if index is None:  # the "(no dataset)" placeholder, or a label this server never offered
            return
        if index == self.dataset_index and self.view is not None:
            return
        self.dataset_index = index
        self.episode_index = None
        entry = self.app.catalog.entry(index)
        if not entry.readable:
            self._clear_view()
            self._set_episode_options({})
            self._report(entry.error or f"{entry.path}: unreadable")
            return
        self.panels.show_status(None)
        self._refresh_episodes()

    def _refresh_episodes(self) -> None:
        """Re-list the episodes of the current dataset under the current filter; keep the selection if it still passes."""
        if self.dataset_index is None:
            return
        entry = self.app.catalog.entry(self.dataset_index)
        if entry.stats is None:
            return
        order = select_episodes(entry.stats, self.panels.episode_filter())
        self._set_episode_options({episode_label(entry.stats, e): e for e in order})
        p = self.panels
        p.episode_summary.content = f"{len(order)} of {entry.num_episodes} episodes shown"
        self._on_episode()

    def _set_episode_options(self, options: dict[str, int]) -> None:
        self._episode_options = options
        self.panels.episode.options = list(options) or [NO_EPISODE]  # may fire _on_episode (same thread, re-entrant lock)

    def _on_episode(self) -> None:
        episode = self._episode_options.get(self.panels.episode.value)
        if episode is None:
            if self.view is not None:
                self._clear_view()
            return
        if episode == self.episode_index and self.view is not None and self.view.dataset_index == self.dataset_index:
            return
        assert self.dataset_index is not None
        self.episode_index = episode
        self.playing = False
        # When the episode was picked (the picker or the dataset changed), not when this callback runs.
        selected_at = max(self.panels.episode.update_timestamp, self.panels.dataset.update_timestamp)
        view = None
        try:
            view = build_view(self.app.catalog, self.dataset_index, episode)
        finally:
            if view is None:  # loading failed: show nothing rather than the previous episode
                self._clear_view()
        self.view = view
        self._generation += 1
        self.panels.set_timeline(view.num_frames)
        self.scene.set_view(view)
        self.panels.show_view(view)
        self.panels.show_status(None)
        # A new episode starts at frame 0, unless the slider was moved after the episode was picked
        # (viser stamps every input update as it arrives; callbacks may run later): that newer input
        # wins, and it is already the slider's value.
        moved_while_loading = self.panels.frame.update_timestamp > selected_at
        self.go_to(int(self.panels.frame.value) if moved_while_loading else 0)

    def _clear_view(self) -> None:
        self.view = None
        self.playing = False
        self._generation += 1
        self.scene.set_view(None)
        self.panels.show_view(None)

    # ------------------------------------------------------------------ time

    def _on_slider(self) -> None:
        # Read the value now, inside the lock, not from the event: viser runs callbacks in a
        # thread pool, so an older slider event may run after a newer one; both then show the
        # newest value, and nothing here ever writes a stale value back to the slider.
        self._show(int(self.panels.frame.value))

    def _on_transport(self, button: str) -> None:
        if self.view is None:
            return
        if button == STEP_BACK:
            self.playing = False
            self.go_to(self.frame - 1)
        elif button == STEP_FWD:
            self.playing = False
            self.go_to(self.frame + 1)
        elif button == PLAY:
            if self.frame >= self.view.num_frames - 1:
                self.go_to(0)
            self._play_accum = 0.0
            self.playing = True
        elif button == PAUSE:
            self.playing = False

    def go_to(self, t: int) -> None:
        """Move to timeline frame ``t`` (clamped to the episode): the slider moves, and its callback draws the frame."""
        view = self.view
        if view is None:
            return
        t = view.clamp(t)
        if int(self.panels.frame.value) != t:
            self.panels.frame.value = t  # fires _on_slider -> _show(t) synchronously (re-entrant lock)
        else:
            self._show(t)

    def _show(self, t: int) -> None:
        """Draw frame ``t`` unless it is already drawn; a value past the episode's end is pulled back onto the slider."""
        view = self.view
        if view is None:
            return
        clamped = view.clamp(t)
        if clamped != t:
            self.panels.frame.value = clamped  # fires _on_slider -> _show(clamped)
            return
        key = (id(view), t, self._generation)
        if self._rendered != key:
            with self.client.atomic():  # the tab applies image, arm, trail and plot updates together
                self.scene.show_frame(view, t)
                self.panels.show_frame(view, t)
            self._rendered = key
            self.frames_shown += 1
        self.frame = t  # set last: whoever reads it (the clock, tests) sees a frame that is drawn

    def tick(self, dt_s: float) -> None:
        """Advance playback by ``dt_s`` seconds of wall time at the selected speed (called by the playback clock)."""
        if not self.lock.acquire(blocking=False):
            return  # busy with a GUI event; try again next tick
        try:
            if self.closed or not self.playing or self.view is None:
                return
            fps = self._fps()
            self._play_accum += dt_s * fps * self.panels.speed_factor()
            steps = int(self._play_accum)
            if steps <= 0:
                return
            self._play_accum -= steps
            last = self.view.num_frames - 1
            self._guarded("play", self.go_to, min(self.frame + steps, last))
            if self.frame >= last:
                self.playing = False
        finally:
            self.lock.release()

    def _fps(self) -> float:
        if self.dataset_index is None:
            return 10.0
        ds = self.app.catalog.entry(self.dataset_index).dataset
        return float(ds.fps) if ds is not None else 10.0

    def close(self) -> None:
        with self.lock:
            self.closed = True
            self.playing = False


class DashboardApp:
    """The running dashboard: start with the constructor, stop with :meth:`stop` (or use as a context manager)."""

    def __init__(self, args: DashboardArgs) -> None:
        self.args = args
        check_bindable(args.host)  # fail fast, before reading any dataset
        self.catalog = Catalog(args.data, episode_cache_size=args.episode_cache)
        self.models = RobotModels()
        self.sessions: dict[int, ClientSession] = {}
        self._sessions_lock = threading.Lock()
        self.server = viser.ViserServer(host=args.host, port=args.port, label="simreal dashboard", verbose=False)
        cam = self.server.initial_camera
        cam.position = INITIAL_CAMERA_POSITION_M
        cam.look_at = INITIAL_CAMERA_LOOK_AT_M
        cam.up = (0.0, 0.0, 1.0)
        self.server.on_client_connect(self._on_connect)
        self.server.on_client_disconnect(self._on_disconnect)
        self._stop = threading.Event()
        self._clock = threading.Thread(target=self._playback_clock, name="dashboard-playback", daemon=True)
        self._clock.start()

    @property
    def host(self) -> str:
        return self.args.host

    @property
    def port(self) -> int:
        """The port actually bound (differs from ``args.port`` for 0 or a taken port)."""
        return int(self.server.get_port())

    @property
    def url(self) -> str:
        host = f"[{self.host}]" if ":" in self.host else self.host
        return f"http://{host}:{self.port}/"

    def _on_connect(self, client: viser.ClientHandle) -> None:
        try:
            session = ClientSession(self, client)
        except Exception:  # noqa: BLE001 - error boundary: one tab failing to build must not take the server down
            log.exception("dashboard client %s: building the page failed", client.client_id)
            try:
                client.add_notification("simreal dashboard", "building this page failed; see the server log", color="red", auto_close_seconds=False)
            except Exception:  # noqa: BLE001 - the tab may already be gone
                pass
            return
        with self._sessions_lock:
            self.sessions[client.client_id] = session
        log.info("dashboard client %s connected", client.client_id)

    def _on_disconnect(self, client: viser.ClientHandle) -> None:
        with self._sessions_lock:
            session = self.sessions.pop(client.client_id, None)
        if session is not None:
            session.close()

    def _playback_clock(self) -> None:
        last = time.monotonic()
        while not self._stop.wait(PLAYBACK_TICK_S):
            now = time.monotonic()
            dt, last = now - last, now
            with self._sessions_lock:
                sessions = list(self.sessions.values())
            for s in sessions:
                s.tick(dt)

    def wait_for_sessions(self, n: int, timeout_s: float = 30.0) -> list[ClientSession]:
        """Block until at least ``n`` tabs are connected and built; returns the sessions (TimeoutError otherwise)."""
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            with self._sessions_lock:
                if len(self.sessions) >= n:
                    return list(self.sessions.values())
            time.sleep(0.05)
        raise TimeoutError(f"dashboard: {n} client(s) expected within {timeout_s} s, {len(self.sessions)} connected")

    def stop(self) -> None:
        """Stop the playback clock and the server."""
        self._stop.set()
        self._clock.join(timeout=2.0)
        self.server.stop()

    def __enter__(self) -> DashboardApp:
        return self

    def __exit__(self, *exc_info: object) -> None:
        self.stop()


def run_dashboard(args: DashboardArgs) -> None:
    """Serve the dashboard until interrupted (Ctrl-C); prints the URL and any unreadable dataset."""
    if not logging.getLogger().handlers:
        logging.basicConfig(level=logging.INFO, format="%(levelname)s %(name)s: %(message)s")
    with DashboardApp(args) as app:
        readable = sum(e.readable for e in app.catalog.entries)
        print(f"simreal dashboard: {readable} dataset(s) at {app.url}  (Ctrl-C to stop)", flush=True)
        for err in app.catalog.errors():
            print(f"simreal dashboard: unreadable (shown in the page): {err}", flush=True)
        try:
            threading.Event().wait()
        except KeyboardInterrupt:
            print("simreal dashboard: stopped", flush=True)
