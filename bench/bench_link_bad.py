"""The lab mission under a bad simulated radio (`dryrun --link bad`), several seeds: collisions, every letter's
entering rate, the longest stall of any drone's state stream. Prints JSON. Each run is a full dry run
(10 drones ≈ 110 s on 2 cores).

    python3 bench/bench_link_bad.py [--link bad] [--seeds 0 1 2] [--drones 10] [--out /tmp/bench-link]
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from fleet.commands.dryrun.world import DryRunFaults, spawned_dry_run


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__)
    p.add_argument("--link", default="bad")
    p.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    p.add_argument("--drones", type=int, default=10)
    p.add_argument("--out", type=Path, default=Path("/tmp/bench-link"))
    args = p.parse_args()
    runs = []
    for seed in args.seeds:
        s = spawned_dry_run(args.drones, args.out / f"seed{seed}", faults=DryRunFaults(link=(args.link,), seed=seed))
        runs.append(
            {
                "seed": seed,
                "exit_code": s["exit_code"],
                "collisions": s.get("collisions"),
                "entering": [[sh["label"], round(sh["entering_rate_max"], 2)] for sh in s.get("shapes", [])],
                "d_min": round(s["d_min"], 3),
                "max_state_age_s": max(c["max_state_age_s"] for c in s["link"].values()),
                "not_landed": s["not_landed"],
                "failsafe_events": len(s.get("failsafe_events", [])),
            }
        )
    print(json.dumps({"link": args.link, "drones": args.drones, "runs": runs}, indent=2))


if __name__ == "__main__":
    main()
