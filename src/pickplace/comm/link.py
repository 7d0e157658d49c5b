"""What a look at the network found when no peer answered: typed, so a caller decides on
the finding (bad input, or nobody there) and never on the words of the phrase."""

from __future__ import annotations

import enum
from dataclasses import dataclass


class LinkFinding(enum.Enum):
    """Whether anything answered at the connect endpoints."""

    LINKED = "linked"  # a link with a peer is up, or the bus is in process: nothing to find
    NOBODY = "nobody"  # nothing accepts a connection at any connect endpoint
    NO_SESSION = "no_session"  # something answers at an endpoint, yet no link came up


@dataclass(frozen=True)
class LinkDiagnosis:
    """The finding, and a phrase saying it for an error line ("" when LINKED)."""

    finding: LinkFinding
    why: str = ""  # e.g. "nothing listens at tcp/127.0.0.1:7447"

    @property
    def answered(self) -> bool:
        """Whether something answers at an endpoint although no link came up (a wrong
        endpoint, key set or protocol: bad input, not a peer that is not there)."""
        return self.finding is LinkFinding.NO_SESSION


LINKED = LinkDiagnosis(LinkFinding.LINKED)
