"""Who may speak on a link: the allow-list of (system id, component id) pairs, and our defaults.

The allow-list is what the guard checks before anything else about a message's content; it is
identification, not authentication (anyone on the network can put any ids in a frame).  Signing
(``signing.py``) is what authenticates.
"""

from __future__ import annotations

from typing import Iterable


class AllowList:
    """The (system id, component id) pairs a process accepts messages from.

    Text form: comma-separated ``SYS:COMP`` with ids 1-255 (system) and 0-255 (component), or
    ``SYS:*`` for every component of a system.  Example: ``1:200`` (our simulator),
    ``1:1,1:200``.
    """

    def __init__(self, entries: Iterable[tuple[int, int | None]]):
        self.entries = tuple(entries)
        if not self.entries:
            raise ValueError("the allow-list is empty: nothing could ever be accepted")
        self._exact = frozenset((s, c) for s, c in self.entries if c is not None)
        self._systems = frozenset(s for s, c in self.entries if c is None)

    @classmethod
    def parse(cls, text: str) -> "AllowList":
        entries = []
        for item in (part.strip() for part in str(text).split(",")):
            sys_text, sep, comp_text = item.partition(":")
            try:
                if not sep:
                    raise ValueError
                system = int(sys_text)
                comp = None if comp_text.strip() == "*" else int(comp_text)
            except ValueError:
                raise ValueError(f"allow-list entry {item!r}: expected SYS:COMP or SYS:* (e.g. 1:200)") from None
            if not 1 <= system <= 255 or (comp is not None and not 0 <= comp <= 255):
                raise ValueError(f"allow-list entry {item!r}: system id 1-255, component id 0-255")
            entries.append((system, comp))
        return cls(entries)

    def __contains__(self, ids: tuple[int, int]) -> bool:
        return ids in self._exact or ids[0] in self._systems

    def __str__(self) -> str:
        return ",".join(f"{s}:{'*' if c is None else c}" for s, c in self.entries)

    def __repr__(self) -> str:
        return f"AllowList.parse({str(self)!r})"


DEFAULT_CONTROLLER_ALLOW = "1:200"  # our simulator (sim_bridge.bridge SIM_SYSTEM_ID:SIM_COMPONENT_ID)
DEFAULT_SIMULATOR_ALLOW = "1:1"  # our controller (mavdob.link.node CONTROLLER_SYSTEM_ID:CONTROLLER_COMPONENT_ID)
