"""Ten clients at once scrub one dashboard: no errors, and each keeps its own place in time.

The clients are headless: each speaks viser's websocket protocol itself
(what the browser's client does, without rendering), so ten of them fit on a
2-core machine next to the server. Every one gets its own GUI and 3-D scene
from the server (the Panda's meshes included) and drives its own slider and
episode picker; the check is on the server's per-client sessions and on the
image updates each client received.

Protocol (viser 1.x). Client to server: msgpack maps ``{"type": <message
class>, ...fields}``. Server to client: ``[u64 msgpack size][u64 zstd size]
[zstd(msgpack {"messages": [...]})][raw binary buffers]``. viser counts a
client as connected after its first ``ViewerCameraMessage``.
"""

from __future__ import annotations

import logging
import threading
import time

import pytest

from test_dashboard import panda_episode, write_dataset
from conftest import wait_until as _wait_until

msgspec = pytest.importorskip("msgspec")
zstandard = pytest.importorskip("zstandard")
ws_client = pytest.importorskip("websockets.sync.client")

N_CLIENTS = 10


class HeadlessClient:
    """A viser client without a browser: records the widgets it is sent and sends GUI updates."""

    def __init__(self, port: int) -> None:
        import viser

        self.ws = ws_client.connect(f"ws://127.0.0.1:{port}", subprotocols=[f"viser-v{viser.__version__}"], max_size=None, open_timeout=30)
        self.widgets: dict[str, str] = {}
        """GUI input label -> uuid."""
        self.image_uuid: str | None = None
        self.image_updates = 0
        self.bytes_received = 0
        self.glb_messages = 0
        self._lock = threading.Lock()
        self._reader = threading.Thread(target=self._read, daemon=True)
        self._reader.start()
        self._send({
            "type": "ViewerCameraMessage", "wxyz": [1.0, 0.0, 0.0, 0.0], "position": [1.3, -0.9, 0.75], "fov": 1.0, "near": 0.01,
            "far": 100.0, "image_height": 480, "image_width": 640, "look_at": [0.45, 0.0, 0.15], "up_direction": [0.0, 0.0, 1.0],
        })

    def _send(self, message: dict) -> None:
        self.ws.send(msgspec.msgpack.encode(message))

    def _read(self) -> None:
        decompressor = zstandard.ZstdDecompressor()
        try:
            while True:
                raw = self.ws.recv()
                n, m = int.from_bytes(raw[:8], "little"), int.from_bytes(raw[8:16], "little")
                messages = msgspec.msgpack.decode(decompressor.decompress(raw[16 : 16 + m], max_output_size=n))["messages"]
                with self._lock:
                    self.bytes_received += len(raw)
                    for msg in messages:
                        kind = msg.get("type")
                        if kind == "GlbMessage":
                            self.glb_messages += 1
                        elif kind == "GuiImageMessage":
                            self.image_uuid = msg["uuid"]
                        elif kind == "GuiUpdateMessage" and msg.get("uuid") == self.image_uuid:
                            self.image_updates += 1
                        elif kind.startswith("Gui") and isinstance(msg.get("props"), dict) and "label" in msg["props"]:
                            self.widgets[msg["props"]["label"]] = msg["uuid"]
        except Exception:  # noqa: BLE001 - the connection closed; the reader just ends
            return

    def set_value(self, label: str, value) -> None:
        """Send a widget's new value, as the browser does when the user changes it."""
        self._send({"type": "GuiUpdateMessage", "uuid": self.widgets[label], "updates": {"value": value}})

    def close(self) -> None:
        self.ws.close()
        self._reader.join(timeout=5)



def wait_until(pred, what: str, timeout_s: float = 60.0):
    """conftest.wait_until with a longer default: ten clients share two cores."""
    return _wait_until(pred, what, timeout_s)


@pytest.fixture(scope="module")
def app(tmp_path_factory):
    from simreal.dashboard import DashboardApp, DashboardArgs

    root = write_dataset(tmp_path_factory.mktemp("dashl") / "reach", [panda_episode(20, 30), panda_episode(21, 26)])
    app = DashboardApp(DashboardArgs(data=(root,), port=0))
    yield app
    app.stop()


def test_ten_clients_scrub_concurrently_and_independently(app, caplog):
    from simreal.dashboard._catalog import episode_label

    caplog.set_level(logging.WARNING)
    clients = [HeadlessClient(app.port) for _ in range(N_CLIENTS)]  # all connect at once: ten pages built in parallel
    try:
        wait_until(lambda: len(app.sessions) == N_CLIENTS and all("frame" in c.widgets and "episode" in c.widgets for c in clients), "ten pages")
        assert all(c.glb_messages >= 30 for c in clients)  # each got its own Panda

        # Which session is whose: client k moves to frame k + 1, one at a time.
        owner = {}
        for k, c in enumerate(clients):
            c.set_value("frame", k + 1)
            owner[k] = wait_until(lambda: next((s for s in app.sessions.values() if s.frame == k + 1 and s not in owner.values()), None), f"client {k}'s session")

        # All scrub at once. Odd clients first switch to episode #1 (26 steps), so sessions also differ in episode.
        label_1 = episode_label(app.catalog.entry(0).stats, 1)
        targets = {k: 2 + 2 * k for k in range(N_CLIENTS)}  # distinct, all within both episodes

        def scrub(k: int) -> None:
            c = clients[k]
            if k % 2:
                c.set_value("episode", label_1)
                wait_until(lambda: owner[k].view is not None and owner[k].view.episode_index == 1, f"client {k} on episode 1")
            for v in (25, 3, 17, 0, 9, 22, targets[k] + 1, targets[k]):
                c.set_value("frame", v)
                time.sleep(0.02)

        threads = [threading.Thread(target=scrub, args=(k,)) for k in range(N_CLIENTS)]
        for t in threads:
            t.start()
        for t in threads:
            t.join(timeout=60)
        wait_until(lambda: all(owner[k].frame == targets[k] for k in range(N_CLIENTS)), "every client at its own frame")

        for k, s in owner.items():
            assert s.episode_index == (1 if k % 2 else 0), (k, s.episode_index)
            assert s.problems == [], (k, s.problems)
            assert s.frames_shown >= 3
        assert app.catalog.episodes.loads <= 2  # ten clients, two episodes, each decoded once
        wait_until(lambda: all(c.image_updates >= 3 for c in clients), "camera images for every client")
        errors = [r.getMessage() for r in caplog.records if r.levelno >= logging.ERROR]
        assert not errors, errors
    finally:
        for c in clients:
            c.close()
    wait_until(lambda: not app.sessions, "sessions to close with their clients")


def test_an_unexpected_failure_stays_in_the_page(app, monkeypatch, caplog):
    """A bug while loading an episode is logged with its traceback and shown in that tab; the tab keeps working."""
    import simreal.dashboard.app as app_mod
    from simreal.dashboard._catalog import episode_label

    real_build_view = app_mod.build_view

    def flaky_build_view(catalog, dataset_index, episode_index):
        if episode_index == 1:
            raise RuntimeError("simulated bug")
        return real_build_view(catalog, dataset_index, episode_index)

    monkeypatch.setattr(app_mod, "build_view", flaky_build_view)
    stats = app.catalog.entry(0).stats
    client = HeadlessClient(app.port)
    try:
        s = wait_until(lambda: next(iter(app.sessions.values()), None), "the session")
        wait_until(lambda: "episode" in client.widgets and s.view is not None, "the page")
        client.set_value("episode", episode_label(stats, 1))
        wait_until(lambda: s.problems, "the failure to reach the page")
        assert "simulated bug" in s.problems[-1] and str(app.catalog.entry(0).path) in s.problems[-1]
        assert any(r.levelno == logging.ERROR and r.exc_info for r in caplog.records)
        client.set_value("episode", episode_label(stats, 0))
        wait_until(lambda: s.view is not None and s.view.episode_index == 0, "episode 0 after the failure")
        client.set_value("frame", 5)
        wait_until(lambda: s.frame == 5, "scrubbing after the failure")
    finally:
        client.close()
    wait_until(lambda: not app.sessions, "the session to close")
