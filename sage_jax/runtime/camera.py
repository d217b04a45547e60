"""Cameras in their own thread: the newest frame with its capture timestamp, stale detection,
and the resize to the policy's input.

Frames are RGB uint8 [H, W, 3] already at the policy's input resolution (``spec.cameras``), made by
:func:`to_policy_input`: centre crop to the target aspect ratio, then ``cv2.resize`` with
``INTER_AREA``.  Episodes recorded with ``run_robot --record`` store exactly these frames, so a policy
trained on them sees at run time what it saw in training.

Implementations:

* :class:`OpenCVCamera` -- a V4L2/UVC device (``--camera 0`` or ``--camera /dev/video2``);
* :class:`SimCamera` -- renders ``env.observe()`` of a simulated scene (``--camera sim``: the scene
  the robot backend or the emulated controller's arm lives in; for tests and dry runs only).
"""

from __future__ import annotations

import dataclasses
import threading
import time
from typing import Callable, Optional

import numpy as np


@dataclasses.dataclass(frozen=True)
class Frame:
    image: np.ndarray  # uint8 [H, W, 3] RGB at the policy's input size
    timestamp: float  # time.monotonic() at capture (minus the configured latency)
    seq: int  # 0, 1, 2, ... per camera


def to_policy_input(image: np.ndarray, hw) -> np.ndarray:
    """Centre crop ``image`` to the aspect ratio of ``hw`` = (H, W[, 3]) and resize to it (uint8 RGB)."""
    import cv2

    image = np.asarray(image)
    if image.ndim != 3 or image.shape[2] != 3:
        raise ValueError(f"camera frame has shape {image.shape}, expected [H, W, 3]")
    H, W = int(hw[0]), int(hw[1])
    h, w = image.shape[:2]
    if (h, w) == (H, W):
        return np.ascontiguousarray(image, dtype=np.uint8)
    target = W / H
    if w / h > target:  # too wide: crop columns
        cw = int(round(h * target))
        x0 = (w - cw) // 2
        image = image[:, x0:x0 + cw]
    elif w / h < target:  # too tall: crop rows
        ch = int(round(w / target))
        y0 = (h - ch) // 2
        image = image[y0:y0 + ch]
    interp = cv2.INTER_AREA if image.shape[0] >= H else cv2.INTER_LINEAR
    return np.ascontiguousarray(cv2.resize(image, (W, H), interpolation=interp), dtype=np.uint8)


class Camera:
    """A frame source running in its own thread. Subclasses implement :meth:`_grab`."""

    name = "camera"

    def __init__(self, hw, *, fps: float = 30.0, latency: float = 0.0):
        self.hw = (int(hw[0]), int(hw[1]))
        self.fps = float(fps)
        self.latency = float(latency)
        self._lock = threading.Lock()
        self._frame: Optional[Frame] = None
        self._stop = threading.Event()
        self._thread: Optional[threading.Thread] = None
        self._error: Optional[BaseException] = None
        self._seq = 0

    # -- subclass API
    def _open(self) -> None:
        pass

    def _grab(self) -> Optional[np.ndarray]:
        """Block until the next raw frame (RGB uint8) is available; None if none came."""
        raise NotImplementedError

    def _close(self) -> None:
        pass

    def _thread_exit(self) -> None:
        """Runs in the camera thread when it ends (e.g. to free a thread-bound GL context)."""

    # -- public API
    def start(self, timeout: float = 10.0) -> "Camera":
        self._open()
        self._thread = threading.Thread(target=self._run, name=f"{self.name}-thread", daemon=True)
        self._thread.start()
        deadline = time.monotonic() + timeout
        while self._frame is None:
            if self._error is not None:
                raise RuntimeError(f"{self.name}: failed to grab a first frame: {self._error!r}") from self._error
            if time.monotonic() > deadline:
                self.stop()
                raise RuntimeError(f"{self.name}: no frame within {timeout:.1f} s of start")
            time.sleep(0.002)
        return self

    def _run(self) -> None:
        try:
            self._loop()
        finally:
            try:
                self._thread_exit()
            except Exception:
                pass

    def _loop(self) -> None:
        period = 1.0 / self.fps if self.fps > 0 else 0.0
        next_t = time.monotonic()
        while not self._stop.is_set():
            try:
                raw = self._grab()
            except BaseException as e:  # reported through latest()/age(): the frame goes stale
                self._error = e
                return
            t = time.monotonic() - self.latency
            if raw is not None:
                img = to_policy_input(raw, self.hw)
                with self._lock:
                    self._frame = Frame(img, t, self._seq)
                    self._seq += 1
            if period:
                next_t += period
                delay = next_t - time.monotonic()
                if delay > 0:
                    self._stop.wait(delay)
                else:
                    next_t = time.monotonic()

    def latest(self) -> Frame:
        with self._lock:
            frame = self._frame
        if frame is None:
            raise RuntimeError(f"{self.name}: not started or no frame yet")
        return frame

    def age(self, now: Optional[float] = None) -> float:
        """Seconds since the newest frame was captured."""
        with self._lock:
            frame = self._frame
        if frame is None:
            return float("inf")
        return (time.monotonic() if now is None else now) - frame.timestamp

    @property
    def error(self) -> Optional[BaseException]:
        return self._error

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=2.0)
        self._close()


class OpenCVCamera(Camera):
    """A UVC/V4L2 device through ``cv2.VideoCapture`` (BGR converted to RGB).

    ``device``: an index (``0``), a V4L2 path (``/dev/video0``, opened with CAP_V4L2), or a video
    file (played at the file's pace; when it ends the camera reports an error and goes stale).
    """

    def __init__(self, device, hw, *, fps: float = 30.0, latency: float = 0.0, capture_size=None):
        super().__init__(hw, fps=0.0, latency=latency)  # the device paces itself
        self.device = int(device) if str(device).isdigit() else str(device)
        self.capture_fps = float(fps)
        self.capture_size = capture_size
        self.name = f"camera[{device}]"
        self._cap = None

    def _open(self) -> None:
        import cv2

        if isinstance(self.device, str) and self.device.startswith("/dev/"):
            cap = cv2.VideoCapture(self.device, cv2.CAP_V4L2)
        else:  # a device index, or a video file (tests)
            cap = cv2.VideoCapture(self.device)
        if not cap.isOpened():
            raise RuntimeError(f"--camera {self.device}: OpenCV could not open the device (expected an index like 0 "
                               "or a path like /dev/video0)")
        cap.set(cv2.CAP_PROP_BUFFERSIZE, 1)
        cap.set(cv2.CAP_PROP_FPS, self.capture_fps)
        if self.capture_size is not None:
            cap.set(cv2.CAP_PROP_FRAME_WIDTH, int(self.capture_size[1]))
            cap.set(cv2.CAP_PROP_FRAME_HEIGHT, int(self.capture_size[0]))
        self._cap = cap

    def _grab(self):
        import cv2

        ok, bgr = self._cap.read()
        if not ok:
            raise RuntimeError(f"camera {self.device}: read failed (device unplugged or stream ended)")
        return cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB)

    def _close(self) -> None:
        if self._cap is not None:
            self._cap.release()
            self._cap = None


class SimCamera(Camera):
    """Renders camera ``camera_name`` of a simulated scene: ``observe()["rgb"][camera_name]``.

    ``observe`` is e.g. ``env.observe`` of the sim env the robot backend drives, or ``arm.observe``
    of the emulated controller's arm.  MuJoCo's EGL context belongs to the thread that created it,
    so all rendering happens in this camera's thread: ``release`` (e.g. ``env.close``, run in the
    calling thread at ``start()``) drops a renderer another thread made, and anything else that
    renders (``env.reset()`` renders its first observation) must go through :meth:`call`.
    Only meaningful for tests and dry runs.
    """

    def __init__(self, observe: Callable[[], dict], hw, *, camera_name: str = "camera0", fps: float = 20.0,
                 release: Optional[Callable[[], None]] = None):
        super().__init__(hw, fps=fps)
        self._observe = observe
        self._release = release
        self.camera_name = camera_name
        self.name = f"sim-camera[{camera_name}]"
        self._calls: list = []
        self._calls_lock = threading.Lock()

    def _open(self) -> None:
        if self._release is not None:
            self._release()

    def _thread_exit(self) -> None:
        if self._release is not None:
            self._release()

    def call(self, fn: Callable, timeout: float = 10.0):
        """Run ``fn()`` in the camera thread (between frames) and return its result."""
        if self._thread is None or not self._thread.is_alive():
            return fn()
        done = threading.Event()
        box: dict = {}
        with self._calls_lock:
            self._calls.append((fn, box, done))
        if not done.wait(timeout):
            raise TimeoutError(f"{self.name}: call did not run within {timeout:.0f} s")
        if "error" in box:
            raise box["error"]
        return box.get("value")

    def _grab(self):
        with self._calls_lock:
            calls, self._calls = self._calls, []
        for fn, box, done in calls:
            try:
                box["value"] = fn()
            except BaseException as e:  # handed back to the caller
                box["error"] = e
            done.set()
        obs = self._observe()
        try:
            return np.asarray(obs["rgb"][self.camera_name])
        except KeyError as e:
            raise RuntimeError(f"{self.name}: the sim observation has no rgb camera {self.camera_name!r} "
                               f"(has {sorted(obs.get('rgb', {}))})") from e
