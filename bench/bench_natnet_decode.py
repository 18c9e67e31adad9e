"""Benchmark: decode one NAT_FRAMEOFDATA of 10 rigid bodies per NatNet version, bare and with Motive's clutter.

Prints JSON: microseconds per decode (best of several timeit repeats) for each version and layout, and the
target (<= 30 µs for the 10-body frame). Run as `python3 bench/bench_natnet_decode.py`.
"""

from __future__ import annotations

import json
import timeit

from mocap import natnet

N_BODIES = 10
TARGET_US = 30.0


def _frame(n: int) -> natnet.FrameOfData:
    """n bodies whose values float32 holds exactly, so the decode can be checked by equality."""
    bodies = tuple(
        natnet.RigidBody(i + 1, (0.25 * i, 1.0, -0.5 * i), (0.5, 0.5, 0.5, 0.5), 2.0**-9, i % 3 != 0) for i in range(n)
    )
    return natnet.FrameOfData(1234, bodies, 12.5, 1_000_000, 1_002_000, 1_003_000)


def _clutter(frame: natnet.FrameOfData) -> natnet.FrameExtras:
    """What Motive adds for each body: a marker set of 4 markers, 4 labeled markers, and the 'all' set."""
    sets = [
        (f"tello{b.id}", tuple((b.position[0] + 0.01 * k, b.position[1], b.position[2]) for k in range(4)))
        for b in frame.rigid_bodies
    ]
    sets.append(("all", tuple(m for _, markers in sets for m in markers)))
    labeled = tuple(((b.id << 16) | k, b.position, 0.014, 4, 0.0002) for b in frame.rigid_bodies for k in range(4))
    return natnet.FrameExtras(marker_sets=tuple(sets), labeled_markers=labeled)


def _time_us(payload: bytes, version: natnet.Version, number: int = 5000) -> float:
    best = min(timeit.repeat(lambda: natnet.decode_frame(payload, version), number=number, repeat=5))
    return 1e6 * best / number


def main() -> None:
    frame = _frame(N_BODIES)
    results = []
    for version in natnet.SUPPORTED_VERSIONS:
        for layout, extras in (("rigid_bodies_only", natnet.FrameExtras()), ("motive_like", _clutter(frame))):
            _, payload = natnet.decode_header(natnet.encode_frame(frame, version, extras))
            if natnet.decode_frame(payload, version).rigid_bodies != frame.rigid_bodies:
                raise SystemExit(f"NatNet {version}: the decoded bodies differ from the encoded ones")
            results.append(
                {
                    "version": f"{version[0]}.{version[1]}",
                    "layout": layout,
                    "bytes": len(payload),
                    "us_per_decode": round(_time_us(payload, version), 2),
                }
            )
    worst = max(r["us_per_decode"] for r in results if r["layout"] == "rigid_bodies_only")
    print(
        json.dumps(
            {
                "bench": "natnet_decode",
                "bodies": N_BODIES,
                "target_us": TARGET_US,
                "worst_rigid_bodies_only_us": worst,
                "meets_target": worst <= TARGET_US,
                "results": results,
            },
            indent=2,
        )
    )


if __name__ == "__main__":
    main()
