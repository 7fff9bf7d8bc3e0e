"""The arm's pose stream on the host's clock. The controller stamps every RTDE state with its own
clock (seconds since it started); the cameras' frames are stamped with the host's monotonic clock.
A sampler thread reads each new state as it arrives and keeps it on the controller's clock; the
offset between the clocks is estimated as the smallest (host receipt time - controller stamp) seen
over the last `window_s`: a state can only arrive after it was stamped, so the fastest arrival
bounds the offset best (the idea of NTP's minimum-delay filter), and a sliding window follows a
slow drift between the two clocks."""

from __future__ import annotations

import collections
import logging
import threading
import time
from typing import Any

from core.geometry import Pose
from core.pose_stream import PoseStream, PoseStreamError

logger = logging.getLogger(__name__)

POLL_S = 0.001  # RTDE states come at 500 Hz (2 ms): a state is read within a millisecond of its arrival


class ClockOffset:
    """host = controller + offset, the offset the smallest receipt delay over the last `window_s`."""

    def __init__(self, window_s: float = 30.0) -> None:
        self._window_s = window_s
        self._candidates: collections.deque[tuple[float, float]] = collections.deque()  # (host_s, offset), offsets increasing
        self._lock = threading.Lock()

    def observe(self, controller_s: float, host_s: float) -> None:
        offset = host_s - controller_s
        with self._lock:
            while self._candidates and self._candidates[-1][1] >= offset:
                self._candidates.pop()
            self._candidates.append((host_s, offset))
            while self._candidates[0][0] < host_s - self._window_s:
                self._candidates.popleft()

    @property
    def offset_s(self) -> float | None:
        with self._lock:
            return self._candidates[0][1] if self._candidates else None


class PoseSampler:
    """Reads `receive` (a ur_rtde RTDEReceiveInterface) on a daemon thread while started."""

    def __init__(self, receive: Any, to_pose: Any, horizon_s: float = 2.0) -> None:
        self._receive = receive
        self._to_pose = to_pose
        self.stream = PoseStream(horizon_s)  # on the controller's clock
        self.clock = ClockOffset()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self.error: str | None = None

    def start(self) -> None:
        self._thread = threading.Thread(target=self._run, name="ur-pose-sampler", daemon=True)
        self._thread.start()

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(1.0)

    def _run(self) -> None:
        last: float | None = None
        while not self._stop.is_set():
            try:
                stamp = float(self._receive.getTimestamp())
                if stamp != last:
                    host = time.monotonic()
                    pose = self._to_pose(list(self._receive.getActualTCPPose()))
                    self.clock.observe(stamp, host)
                    if last is None or stamp > last:
                        self.stream.add(stamp, pose)
                    last = stamp
            except (RuntimeError, PoseStreamError) as exc:  # a lost connection: the arm's own checks report it
                self.error = str(exc)
                logger.debug("pose sampler: %s", exc)
            time.sleep(POLL_S)

    def pose_at(self, host_monotonic_s: float, wait_s: float = 0.05) -> Pose:
        """The reported pose at a host instant; waits up to `wait_s` for a state stamped after it."""
        offset = self.clock.offset_s
        if offset is None:
            raise PoseStreamError("pose stream: no robot state received yet")
        deadline = time.monotonic() + wait_s
        while True:
            try:
                return self.stream.pose_at(host_monotonic_s - offset)
            except PoseStreamError:
                if time.monotonic() > deadline:
                    raise
                time.sleep(POLL_S)
