"""Putting an observation together from its messages (ROS-free): the vector part and the camera images.

The simulator publishes a decision state's observation as one ``Observation`` message (episode,
step, the names of its cameras, the vector part) and one image per camera, all with the same
header stamp, in any order. :class:`ObservationAssembler` collects them by stamp and hands out
the complete observation once every part has arrived. It holds at most ``capacity`` incomplete
observations (the oldest is dropped), so its memory is bounded whatever arrives.
"""

from __future__ import annotations

from collections import OrderedDict
from dataclasses import dataclass, field

import numpy as np

from wtp_reactive.ensemble import VECTOR


@dataclass
class _Pending:
    episode: int | None = None
    step: int | None = None
    cameras: tuple[str, ...] | None = None
    vector: np.ndarray | None = None
    images: dict[str, np.ndarray] = field(default_factory=dict)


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
        self, stamp_ns: int, episode: int, step: int, cameras: tuple[str, ...], vector: np.ndarray
    ) -> AssembledObservation | None:
        """The vector part and camera list of a state; the observation if it is now complete."""
        entry = self._entry(stamp_ns)
        entry.episode, entry.step, entry.cameras = episode, step, cameras
        entry.vector = vector if vector.size else None
        return self._complete(stamp_ns)

    def add_image(self, stamp_ns: int, camera: str, image: np.ndarray) -> AssembledObservation | None:
        """One camera image of a state; the observation if it is now complete."""
        self._entry(stamp_ns).images[camera] = image
        return self._complete(stamp_ns)

    def _complete(self, stamp_ns: int) -> AssembledObservation | None:
        entry = self._pending[stamp_ns]
        if entry.cameras is None or any(name not in entry.images for name in entry.cameras):
            return None
        del self._pending[stamp_ns]
        parts = {name: entry.images[name] for name in entry.cameras}
        if entry.vector is not None:
            parts[VECTOR] = entry.vector
        assert entry.episode is not None and entry.step is not None
        return AssembledObservation(entry.episode, entry.step, stamp_ns, parts)
