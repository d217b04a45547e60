"""`label serve`: a local labeling page (stdlib http.server, bound to 127.0.0.1 by default).

A person scrubs an episode's frames, marks where each stage starts with the keyboard,
sees the current stage, and saves; episodes chosen by `label select` come first.

JSON API (used by ``static/label.html``)::

    GET  /api/episodes                      stage names, fps, episodes (id, length, label source), order
    GET  /api/episode?episode=I             length, cameras, boundaries of the labels on disk (if any)
    GET  /api/frame?episode=I&t=T&cam=C     one frame as PNG
    POST /api/labels  {"episode": I, "boundaries": [[frame, stage], ...]}   -> manual labels on disk

A POST is validated completely (frames in range, stage ids in [0, K)) before anything is written.
"""

from __future__ import annotations

import json
import threading
from http import HTTPStatus
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from pathlib import Path
from urllib.parse import parse_qs, urlparse

import cv2
import numpy as np

from sage_jax.data.dataset import Dataset, DatasetError
from sage_jax.labeling.boundaries import BoundaryError, boundaries_from_stages, stages_from_boundaries, write_manual
from sage_jax.labeling.workspace import read_selection

STATIC = Path(__file__).parent / "static"


def episode_order(dataset: Dataset) -> list[int]:
    """Selected-but-unlabeled episodes first (in selection order), then other unlabeled, then labeled."""
    manual = set()
    for i in range(len(dataset)):
        lab = dataset.read_labels(i)
        if lab is not None and lab.source == "manual":
            manual.add(i)
    selected = read_selection(dataset)
    first = [i for i in selected if i not in manual]
    rest = [i for i in range(len(dataset)) if i not in manual and i not in first]
    return first + rest + [i for i in selected if i in manual] + sorted(manual - set(selected))


class LabelingServer:
    def __init__(self, dataset: Dataset, host: str = "127.0.0.1", port: int = 8765):
        self.dataset = dataset
        self.lock = threading.Lock()
        handler = type("Handler", (_Handler,), {"app": self})
        self.httpd = ThreadingHTTPServer((host, port), handler)
        self.httpd.daemon_threads = True
        self._thread = None

    @property
    def url(self) -> str:
        host, port = self.httpd.server_address[:2]
        return f"http://{host}:{port}/"

    def serve_forever(self):
        self.httpd.serve_forever()

    def start(self) -> "LabelingServer":
        self._thread = threading.Thread(target=self.httpd.serve_forever, daemon=True)
        self._thread.start()
        return self

    def stop(self):
        self.httpd.shutdown()
        self.httpd.server_close()

    # -------------------------------------------------------------- API
    def episodes(self) -> dict:
        ds = self.dataset
        selected = set(read_selection(ds))
        eps = []
        for i, (eid, length) in enumerate(zip(ds.episode_ids, ds.lengths)):
            lab = ds.read_labels(i)
            eps.append({"index": i, "id": eid, "length": length, "source": lab.source if lab else None,
                        "selected": i in selected})
        return {"task": ds.task, "fps": ds.fps, "stage_names": ds.stage_names, "cameras": sorted(ds.cameras),
                "episodes": eps, "order": episode_order(ds)}

    def episode(self, i: int) -> dict:
        ds = self.dataset
        i = ds.index_of(i)
        lab = ds.read_labels(i)
        bounds = boundaries_from_stages(lab.stage) if lab is not None and (lab.stage >= 0).all() else []
        return {"index": i, "id": ds.episode_ids[i], "length": ds.lengths[i], "cameras": sorted(ds.cameras),
                "source": lab.source if lab else None, "boundaries": bounds}

    def frame_png(self, i: int, t: int, cam: str) -> bytes:
        ds = self.dataset
        i = ds.index_of(i)
        if cam not in ds.cameras:
            raise DatasetError(f"camera {cam!r} not in {sorted(ds.cameras)}")
        if not 0 <= t < ds.lengths[i]:
            raise DatasetError(f"frame {t} is out of range [0, {ds.lengths[i]})")
        rgb = np.asarray(ds.load_episode(i).rgb[cam][t])
        ok, buf = cv2.imencode(".png", cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR))
        if not ok:
            raise DatasetError("could not encode the frame as PNG")
        return buf.tobytes()

    def save(self, body: dict) -> dict:
        ds = self.dataset
        if not isinstance(body, dict) or "episode" not in body or "boundaries" not in body:
            raise BoundaryError('expected {"episode": index, "boundaries": [[frame, stage], ...]}')
        i = ds.index_of(int(body["episode"]))
        pairs = body["boundaries"]
        if not isinstance(pairs, list) or not all(isinstance(p, list) and len(p) == 2 for p in pairs):
            raise BoundaryError("boundaries must be a list of [frame, stage] pairs")
        stages = stages_from_boundaries([(int(f), int(s)) for f, s in pairs], ds.lengths[i], ds.num_stages,
                                        f"episode {ds.episode_ids[i]}")
        with self.lock:
            write_manual(ds, {i: stages})
        return {"ok": True, "episode": ds.episode_ids[i], "frames": int(len(stages)),
                "boundaries": boundaries_from_stages(stages)}


class _Handler(BaseHTTPRequestHandler):
    app: LabelingServer

    def log_message(self, fmt, *args):  # quiet by default
        pass

    def _send(self, status, body: bytes, ctype: str):
        self.send_response(status)
        self.send_header("Content-Type", ctype)
        self.send_header("Content-Length", str(len(body)))
        self.send_header("Cache-Control", "no-store")
        self.end_headers()
        self.wfile.write(body)

    def _json(self, obj, status=HTTPStatus.OK):
        self._send(status, json.dumps(obj).encode(), "application/json")

    def _error(self, e: Exception, status=HTTPStatus.BAD_REQUEST):
        self._json({"ok": False, "error": str(e)}, status)

    def do_GET(self):
        url = urlparse(self.path)
        q = {k: v[0] for k, v in parse_qs(url.query).items()}
        try:
            if url.path in ("/", "/index.html"):
                self._send(HTTPStatus.OK, (STATIC / "label.html").read_bytes(), "text/html; charset=utf-8")
            elif url.path == "/api/episodes":
                self._json(self.app.episodes())
            elif url.path == "/api/episode":
                self._json(self.app.episode(int(q["episode"])))
            elif url.path == "/api/frame":
                cam = q.get("cam") or sorted(self.app.dataset.cameras)[0]
                self._send(HTTPStatus.OK, self.app.frame_png(int(q["episode"]), int(q["t"]), cam), "image/png")
            else:
                self._error(FileNotFoundError(f"no such page {url.path}"), HTTPStatus.NOT_FOUND)
        except (KeyError, ValueError, DatasetError) as e:
            self._error(e)

    def do_POST(self):
        url = urlparse(self.path)
        try:
            if url.path != "/api/labels":
                return self._error(FileNotFoundError(f"no such endpoint {url.path}"), HTTPStatus.NOT_FOUND)
            n = int(self.headers.get("Content-Length", "0"))
            body = json.loads(self.rfile.read(n) or b"null")
            self._json(self.app.save(body))
        except (KeyError, ValueError, TypeError, DatasetError) as e:
            self._error(e)
