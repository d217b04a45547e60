"""The labeling page: its JSON API, and the page itself driven in headless Chromium."""

import json
import urllib.error
import urllib.request

import numpy as np
import pytest

from sage_jax.labeling.selection import select
from sage_jax.labeling.server import LabelingServer

from label_helpers import tiny_workspace
from label_webdriver import Browser, find_chromium


@pytest.fixture
def served(tmp_path):
    ws = tiny_workspace(tmp_path)
    info = select(ws, 2, method="random", seed=1)
    server = LabelingServer(ws, "127.0.0.1", 0).start()
    yield ws, server, info["indices"]
    server.stop()


def _post(url, body):
    req = urllib.request.Request(url, json.dumps(body).encode(), {"Content-Type": "application/json"})
    try:
        with urllib.request.urlopen(req, timeout=10) as r:
            return r.status, json.loads(r.read())
    except urllib.error.HTTPError as e:
        return e.code, json.loads(e.read())


def test_api_orders_selected_first_and_rejects_bad_labels(served):
    ws, server, selected = served
    with urllib.request.urlopen(server.url + "api/episodes") as r:
        meta = json.loads(r.read())
    assert meta["order"][:2] == selected and meta["stage_names"] == ws.stage_names
    with urllib.request.urlopen(server.url + f"api/frame?episode=0&t=3") as r:
        assert r.headers["Content-Type"] == "image/png" and r.read()[:4] == b"\x89PNG"
    for bad in ({"episode": 0, "boundaries": [[0, 0], [5, 7]]}, {"episode": 0, "boundaries": [[0, 0], [9999, 1]]},
                {"episode": 99, "boundaries": [[0, 0]]}, {"boundaries": []}):
        status, out = _post(server.url + "api/labels", bad)
        assert status == 400 and not out["ok"] and out["error"]
    assert not list((ws.root / "labels").iterdir())
    status, out = _post(server.url + "api/labels", {"episode": 0, "boundaries": [[0, 0], [4, 2]]})
    assert status == 200 and out["ok"]
    assert ws.read_labels(0).source == "manual" and ws.read_labels(0).stage[4] == 2


def test_label_an_episode_in_headless_chromium(served):
    found = find_chromium()
    if found is None:
        pytest.skip("headless Chromium not installed: apt-get install -y chromium chromium-driver")
    ws, server, selected = served
    browser = Browser(*found)
    try:
        browser.get(server.url)
        browser.wait("return window.labeler && window.labeler.state.ready")
        first = selected[0]
        assert browser.js("return window.labeler.state.episode.index") == first  # episodes to label first
        browser.wait("const i = document.getElementById('frame'); return i.complete && i.naturalWidth > 0")
        browser.keys(*["ArrowRight"] * 5)
        assert browser.js("return window.labeler.state.t") == 5
        browser.keys("2")  # stage 2 (id 1) starts at frame 5
        browser.keys("ArrowRight", shift=True)  # +10
        browser.keys("b")  # the next stage starts at frame 15
        assert browser.js("return window.labeler.state.t") == 15
        assert browser.js("return document.getElementById('stage').textContent") == f"3: {ws.stage_names[2]}"
        browser.keys("ArrowLeft", "9")  # no stage 9 in a 3-stage task: refused, nothing marked
        assert "no stage 9" in browser.js("return document.getElementById('status').textContent")
        browser.keys("s")
        browser.wait("return window.labeler.state.saved === 1")
        labels = ws.read_labels(first)
        T = ws.lengths[first]
        assert labels.source == "manual"
        np.testing.assert_array_equal(labels.stage, np.array([0] * 5 + [1] * 10 + [2] * (T - 15)))
        np.testing.assert_array_equal(labels.confidence, 1.0)
        browser.keys("n")  # next episode: the second selected one, still unlabeled
        browser.wait(f"return window.labeler.state.ready && window.labeler.state.episode.index === {selected[1]}")
        assert browser.js("return window.labeler.state.episode.source") is None
    finally:
        browser.close()
