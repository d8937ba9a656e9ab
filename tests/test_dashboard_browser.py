"""The dashboard end to end in a real headless Chromium (Debian's, driven by Playwright).

One server for the module, serving a reach dataset, a push dataset, a
sim/real pair, a dataset with one corrupt video and a corrupt dataset. The
checks look at both sides: the server's per-client state (frame, arm
configuration, scene-node transforms, plot markers) and what the page
actually received (image bytes, scene-node poses in viser's three.js scene
tree, uPlot data, text). Screenshots go to the ``artifacts_dir``.

Chromium without a GPU renders WebGL through SwiftShader; it needs
``--use-angle=swiftshader --enable-unsafe-swiftshader``.
"""

from __future__ import annotations

import logging
import os
import time
from pathlib import Path

import numpy as np
import pytest

from test_dashboard import make_all, panda_episode, write_dataset
from conftest import wait_until

CHROMIUM = "/usr/bin/chromium"
CHROMIUM_FLAGS = [
    "--no-sandbox",
    "--disable-gpu",
    "--use-angle=swiftshader",
    "--enable-unsafe-swiftshader",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
    "--no-first-run",
]
ARM_NODE = "/robot/visual/panda_link1/panda_link2/panda_link3/panda_link4"
"""A joint frame of the solid arm; its pose follows joints 1-3."""

pytestmark = [
    pytest.mark.skipif(not os.path.exists(CHROMIUM), reason=f"{CHROMIUM} missing (scripts/setup.sh --test installs Debian's chromium)"),
]
sync_api = pytest.importorskip("playwright.sync_api", reason="playwright missing (install the test extra)")


# ----------------------------------------------------------------------------- fixtures


def write_bad_video(root: Path) -> Path:
    """A readable dataset of 2 episodes whose second episode's mp4 is truncated (fails only when loaded)."""
    from simreal.data import EpisodeDataset

    write_dataset(root, [panda_episode(5, 10), panda_episode(6, 10)])
    video = EpisodeDataset.open(root).video_path(1)
    video.write_bytes(video.read_bytes()[:200])
    return root


@pytest.fixture(scope="module")
def served(tmp_path_factory):
    from simreal.dashboard import DashboardApp, DashboardArgs

    root = tmp_path_factory.mktemp("dashb")
    dirs = make_all(root)
    dirs["badvideo"] = write_bad_video(root / "badvideo")
    app = DashboardApp(DashboardArgs(data=(dirs["reach"], dirs["push"], dirs["gap"], dirs["badvideo"], dirs["broken"]), port=0))
    assert app.host == "127.0.0.1"
    yield app, dirs
    app.stop()


@pytest.fixture(scope="module")
def browser():
    with sync_api.sync_playwright() as p:
        b = p.chromium.launch(executable_path=CHROMIUM, headless=True, args=CHROMIUM_FLAGS)
        yield b
        b.close()


@pytest.fixture(scope="module")
def tab(served, browser):
    """One tab for the module's tests (loading the arm into SwiftShader costs seconds) and its session."""
    app, _ = served
    page, session = open_page(browser, app)
    yield page, session
    page.close()


# ----------------------------------------------------------------------------- helpers


def open_page(browser, app, width=1200, height=900):
    """A new tab on the dashboard and its server-side session, once the arm has rendered.

    The 3-D view renders at 0.3 of full resolution (viser's ``fixedDpr`` URL option)
    while the test clicks around: SwiftShader's per-frame cost is per pixel.
    """
    before = set(app.sessions)
    page = browser.new_page(viewport={"width": width, "height": height})
    page.goto(app.url + "?fixedDpr=0.3")
    page.wait_for_selector("canvas")
    session = wait_until(lambda: next((s for cid, s in list(app.sessions.items()) if cid not in before), None), "the tab's session")
    wait_until(lambda: session.view is not None, "the first episode")
    # The scene really renders: the Panda's meshes are tens of thousands of triangles.
    page.wait_for_function("() => (window.__viserTestpoints?.rendererInfo?.render?.triangles ?? 0) > 20000", timeout=60_000)
    return page, session


def pick(page, label: str, option: str) -> None:
    """Choose the dropdown option that contains ``option`` in the dropdown labelled ``label``."""
    page.get_by_label(label, exact=True).click()
    page.get_by_role("option").filter(has_text=option).first.click()


def click_slider(page, fraction: float) -> None:
    """Click the frame slider's track at ``fraction`` of its width."""
    track = page.locator(".mantine-Slider-root").first
    track.scroll_into_view_if_needed()
    box = track.bounding_box()
    page.mouse.click(box["x"] + fraction * box["width"], box["y"] + box["height"] / 2)


def camera_image(page) -> tuple[str, int, int] | None:
    """``(src, byte length, FNV-1a hash)`` of the camera image the page shows, or None while the page is swapping it.

    viser revokes an image's blob URL when a new frame replaces it, so a fetch can race the swap and fail; that
    reads as "not yet" (None) and callers poll with ``wait_until``.
    """
    value = page.evaluate(
        """async () => {
            const img = [...document.querySelectorAll('img')].find(i => i.src.startsWith('blob:'));
            if (!img) return null;
            let bytes;
            try { bytes = new Uint8Array(await (await fetch(img.src)).arrayBuffer()); } catch (e) { return null; }
            let h = 2166136261;
            for (const b of bytes) { h ^= b; h = Math.imul(h, 16777619) >>> 0; }
            return [img.src, bytes.length, h];
        }"""
    )
    return None if value is None else tuple(value)


def page_node_wxyz(page, name: str) -> list[float]:
    """The orientation of a scene node as the page's three.js scene holds it."""
    return page.evaluate("(n) => Array.from(window.__viserMutable.nodePoseData[n]?.wxyz ?? [])", name)


def page_plot_markers(page) -> list[int]:
    """For each uPlot chart in the page, the index where its marker series (the last) is finite."""
    return page.evaluate(
        """() => Object.values(window.__viserTestpoints?.uplots ?? {}).map(({chart}) => {
            const m = chart.data[chart.data.length - 1];
            return Array.from(m).findIndex(v => v !== null && !Number.isNaN(v));
        })"""
    )


def screenshot(page, path: Path) -> None:
    """Full-resolution screenshot with the camera image scrolled into view in the control panel."""
    close = page.locator(".mantine-Notification-closeButton")  # viser's "software WebGL" notice
    if close.count():
        close.first.click()
    page.evaluate("() => window.__viserTestpoints.devSettings.set({fixedDpr: 1})")
    page.locator("img[src^='blob:']").first.scroll_into_view_if_needed()
    time.sleep(1.0)  # let SwiftShader draw a full-resolution frame
    page.screenshot(path=str(path))
    page.evaluate("() => window.__viserTestpoints.devSettings.set({fixedDpr: 0.3})")


def assert_no_server_errors(caplog, capfd) -> None:
    errors = [r for r in caplog.records if r.levelno >= logging.ERROR]
    assert not errors, [r.getMessage() for r in errors]
    assert "Traceback" not in capfd.readouterr().err


# ----------------------------------------------------------------------------- tests


def test_pick_scrub_play_and_pair_in_chromium(served, tab, artifacts_dir, caplog, capfd):
    app, dirs = served
    page, s = tab
    caplog.set_level(logging.WARNING)
    assert s.dataset_index == 0 and s.episode_index == 0 and s.frame == 0

    # Pick an episode through the page.
    pick(page, "episode", "#2 ")
    wait_until(lambda: s.view is not None and s.view.episode_index == 2, "episode #2")
    img0 = wait_until(lambda: camera_image(page), "the camera image in the page")
    cfg0, poses0 = s.scene.robot_cfg.copy(), s.scene.robot_node_poses()
    wxyz0 = page_node_wxyz(page, ARM_NODE)
    assert len(wxyz0) == 4

    # Move the slider: click on its track, then one step with the keyboard.
    click_slider(page, 0.6)
    wait_until(lambda: s.frame >= 8, "the slider click to move the frame")
    f1 = s.frame
    page.get_by_role("slider").press("ArrowRight")
    wait_until(lambda: s.frame == f1 + 1, "ArrowRight to step one frame")
    t = s.frame
    # Server side: this client's state, arm configuration and node transforms moved.
    assert not np.allclose(s.scene.robot_cfg, cfg0)
    moved = [n for n, pose in s.scene.robot_node_poses().items() if not np.allclose(pose[0], poses0[n][0])]
    assert ARM_NODE in moved
    assert s.panels.plots.marker_frames() == [t] * 4
    # Page side: new image bytes, the arm node re-posed in three.js, slider and plot markers at t.
    img1 = wait_until(lambda: (lambda im: im if im and im[0] != img0[0] else None)(camera_image(page)),
                      "a new camera image in the page")
    assert img1[2] != img0[2]
    wait_until(lambda: not np.allclose(page_node_wxyz(page, ARM_NODE), wxyz0, atol=1e-6), "the arm to move in the page")
    assert page.get_by_role("slider").get_attribute("aria-valuenow") == str(t)
    wait_until(lambda: page_plot_markers(page) == [t] * 4, "plot markers at the current frame")

    # Step and play buttons.
    page.get_by_role("button", name="+1 ▶").click()
    wait_until(lambda: s.frame == t + 1, "+1 to step")
    page.get_by_role("button", name="◀ -1").click()
    wait_until(lambda: s.frame == t, "-1 to step back")
    page.get_by_role("button", name="▶ play").click()
    wait_until(lambda: s.frame >= t + 3, "playback to advance", timeout_s=20)
    page.get_by_role("button", name="❚❚ pause").click()
    wait_until(lambda: not s.playing, "pause")
    screenshot(page, artifacts_dir / "dashboard_episode.png")

    # A sim/real pair: ghost arm, three image tiles, divergence readout and chart.
    pick(page, "dataset", "pairs/default/real")
    wait_until(lambda: s.view is not None and s.view.paired, "the paired episode")
    click_slider(page, 0.5)
    wait_until(lambda: s.frame >= 5 and s.scene.ghost_cfg is not None, "the paired episode to scrub")
    assert not np.allclose(s.scene.ghost_cfg, s.scene.robot_cfg)  # the real joints drift from sim
    page.get_by_text("sim vs reality").first.wait_for()
    assert "EE Δ" in page.inner_text("body")
    wait_until(lambda: len(page_plot_markers(page)) == 5, "the divergence chart")
    screenshot(page, artifacts_dir / "dashboard_pair.png")
    assert s.problems == []
    assert_no_server_errors(caplog, capfd)


def test_unreadable_datasets_show_in_the_page_and_the_rest_keeps_working(served, tab, caplog, capfd):
    app, dirs = served
    page, s = tab
    caplog.set_level(logging.WARNING)
    # Start-up failure: listed in the page with its path and reason.
    body = page.inner_text("body")
    assert "Unreadable datasets" in body and str(dirs["broken"] / "meta" / "info.json") in body and "not valid JSON" in body

    # Selecting it shows the problem instead of an episode.
    pick(page, "dataset", "(unreadable)")
    wait_until(lambda: s.view is None and s.problems, "the unreadable dataset's message")
    page.get_by_text("Problem:").first.wait_for()

    # A readable dataset whose episode #1 has a truncated video: that episode fails in the page, #0 works.
    pick(page, "dataset", "badvideo")
    wait_until(lambda: s.view is not None and s.view.title.startswith(str(dirs["badvideo"])), "the bad-video dataset")
    pick(page, "episode", "#1 ")
    wait_until(lambda: any("file-001.mp4" in p for p in s.problems), "the corrupt video's message")
    assert s.view is None
    wait_until(lambda: "file-001.mp4" in page.inner_text("body"), "the message naming the mp4 in the page")
    pick(page, "episode", "#0 ")
    wait_until(lambda: s.view is not None and s.view.episode_index == 0, "episode #0 to load")

    # The others are still served: pick the reach dataset and scrub.
    pick(page, "dataset", "reach_sim")
    wait_until(lambda: s.view is not None and s.view.title.startswith(str(dirs["reach"])), "the reach dataset")
    click_slider(page, 0.5)
    wait_until(lambda: s.frame > 5, "scrubbing after the errors")
    assert_no_server_errors(caplog, capfd)
