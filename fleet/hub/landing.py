"""The end of every flight: no drone is left in the air while the manager lives.

`land_the_rest` commands `land` to every drone whose state does not show it on the ground (in parallel, re-sent
until the state confirms it, `emergency` once `cut()` turns true — the second Ctrl-C), and gives a drone up
only when its link has been silent for the link's give-up time; a lost drone that answers again within it is
landed. `summary_line` is the one line the CLI prints about those left.
"""

from __future__ import annotations

import logging
from collections.abc import Callable, Sequence
from typing import Any

log = logging.getLogger(__name__)


def land_the_rest(link: Any, names: Sequence[str], cut: Callable[[], bool] | None = None) -> dict[str, str]:
    """Land the drones of `names` not confirmed on the ground; {drone: why} for those still not confirmed."""
    from fleet.hub.drone_link import DroneLinkError

    up = [n for n in names if not link.on_ground(n)]
    if not up:
        return {}
    log.warning("landing the drones not confirmed on the ground: %s", ", ".join(up))
    try:
        link.land(*up, cut=cut)
    except DroneLinkError as exc:
        return {n: exc.failures[n] for n in up if n in exc.failures}
    return {}


def summary_line(not_landed: dict[str, str]) -> str:
    """'not confirmed landed: tello1 (…), tello3 (…)', or '' when every drone is down."""
    if not not_landed:
        return ""
    return "not confirmed landed: " + ", ".join(f"{n} ({why.split(': ', 1)[-1]})" for n, why in not_landed.items())
