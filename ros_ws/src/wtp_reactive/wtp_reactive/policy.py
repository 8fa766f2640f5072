"""The reactive option's protocol: what the meta level needs of any reactive policy."""

from __future__ import annotations

from typing import Protocol

from wtp_reactive.ensemble import Observation
from wtp_sim.interface.records import ReactiveOutput


class ReactivePolicy(Protocol):
    """A reactive policy: one observation in, an action and an uncertainty score out.

    ``uncertainty_scale`` is the largest uncertainty the policy can report; the meta-observation
    normalises by it. :class:`wtp_reactive.ReactiveEnsemble` is the implementation.
    """

    @property
    def uncertainty_scale(self) -> float: ...

    def act(self, observation: Observation) -> ReactiveOutput:
        """The action and uncertainty for one observation."""
        ...
