"""Putting an observation together from its messages (ROS-free): the vector part and the camera images.

The simulator publishes a decision state's observation as one ``Observation`` message (episode,
step, the names of its cameras, the vector part) and one image per camera, all with the same
header stamp, in any order. :class:`ObservationAssembler` collects them by stamp and hands out
the complete observation once every part has arrived. It holds at most ``capacity`` incomplete
observations (the oldest is dropped), so its memory is bounded whatever arrives.

In an authenticated graph the (checked) ``Observation`` lists the SHA-256 of each of its images
(:mod:`wtp_sim.interface.auth`): an image is used only if its digest is the listed one. Images that arrive
before their ``Observation`` wait as candidates (at most :data:`CANDIDATES` per camera, the oldest
dropped); every image not used is counted in ``refused``. Without digests the latest image of a
camera is used.
"""

from __future__ import annotations

from collections import OrderedDict
from dataclasses import dataclass, field

import numpy as np

from wtp_reactive.ensemble import VECTOR

CANDIDATES = 4
"""Images of one camera and stamp kept while their Observation has not arrived."""


@dataclass
class _Pending:
    episode: int | None = None
    step: int | None = None
    cameras: tuple[str, ...] | None = None
    vector: np.ndarray | None = None
    digests: tuple[bytes, ...] | None = None
    images: dict[str, list[tuple[bytes, np.ndarray]]] = field(default_factory=dict)


@dataclass(frozen=True)
class AssembledObservation:
    """A complete observation of one state."""

    episode: int
    step: int
    stamp_ns: int
    parts: dict[str, np.ndarray]


class ObservationAssembler:
    """Collects observation parts by stamp (module docstring)."""

    def __init__(self, capacity: int = 32) -> None:
        self.capacity = capacity
        self.dropped = 0
        """Incomplete observations dropped for capacity."""
        self.refused = 0
        """Images refused: their digest is not the one their Observation lists."""
        self._pending: OrderedDict[int, _Pending] = OrderedDict()

    def _entry(self, stamp_ns: int) -> _Pending:
        entry = self._pending.get(stamp_ns)
        if entry is None:
            entry = self._pending[stamp_ns] = _Pending()
            while len(self._pending) > self.capacity:
                self._pending.popitem(last=False)
                self.dropped += 1
        return entry

    def add_observation(
        self,
        stamp_ns: int,
        episode: int,
        step: int,
        cameras: tuple[str, ...],
        vector: np.ndarray,
        digests: tuple[bytes, ...] | None = None,
    ) -> AssembledObservation | None:
        """The vector part and camera list of a state (and its images' digests, if authenticated);
        the observation if it is now complete.

        Raises:
            ValueError: ``digests`` do not match ``cameras`` one to one.
        """
        if digests is not None and len(digests) != len(cameras):
            raise ValueError(f"{len(digests)} image digests for {len(cameras)} cameras")
        entry = self._entry(stamp_ns)
        entry.episode, entry.step, entry.cameras, entry.digests = episode, step, cameras, digests
        entry.vector = vector if vector.size else None
        return self._complete(stamp_ns)

    def add_image(
        self, stamp_ns: int, camera: str, image: np.ndarray, digest: bytes = b""
    ) -> AssembledObservation | None:
        """One camera image of a state (``digest``: SHA-256 of its message); the observation if it is now complete."""
        entry = self._entry(stamp_ns)
        wanted = self._wanted(entry, camera)
        if wanted is not None and digest != wanted:
            self.refused += 1
            return None
        candidates = entry.images.setdefault(camera, [])
        candidates.append((digest, image))
        if len(candidates) > CANDIDATES:
            del candidates[0]
            self.refused += entry.digests is not None or digest != b""
        return self._complete(stamp_ns)

    @staticmethod
    def _wanted(entry: _Pending, camera: str) -> bytes | None:
        if entry.digests is None or entry.cameras is None or camera not in entry.cameras:
            return None
        return entry.digests[entry.cameras.index(camera)]

    def _complete(self, stamp_ns: int) -> AssembledObservation | None:
        entry = self._pending[stamp_ns]
        if entry.cameras is None:
            return None
        chosen: dict[str, np.ndarray] = {}
        for name in entry.cameras:
            wanted = self._wanted(entry, name)
            images = [image for digest, image in entry.images.get(name, []) if wanted is None or digest == wanted]
            if not images:
                return None
            chosen[name] = images[-1]
        del self._pending[stamp_ns]
        if entry.digests is not None:  # authenticated: every image but the chosen ones was not the sim's
            self.refused += sum(len(c) for c in entry.images.values()) - len(chosen)
        parts = dict(chosen)
        if entry.vector is not None:
            parts[VECTOR] = entry.vector
        assert entry.episode is not None and entry.step is not None
        return AssembledObservation(entry.episode, entry.step, stamp_ns, parts)
