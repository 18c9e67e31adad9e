"""A sweep's report, from its rows alone (`study`): each metric's mean ± std over seeds against each swept
parameter, the Pareto set of entering/coverage against d_min and jerk, the best setting by a named objective.
Writes DIR/report/report.md, settings.csv and the figures (`figures`).
"""

from __future__ import annotations

import csv
from collections.abc import Sequence
from pathlib import Path

from common.errors import InputError
from fleet.offline.sweep import figures
from fleet.offline.sweep.store import read_rows
from fleet.offline.sweep.study import (
    HEADLINE,
    OBJECTIVES,
    Setting,
    Study,
    best,
    cell,
    fmt,
    objective_points,
    pareto,
    study,
)


def write(directory: Path, objective: str = "balanced") -> list[str]:
    """Draw the report of the directory's rows into DIR/report/; the lines that sum it up."""
    if not directory.is_dir():
        raise InputError(f"--report {directory}: no such directory")
    st = study(read_rows(directory))
    out = directory / "report"
    out.mkdir(exist_ok=True)
    drawn = figures.draw_all(out, st)
    top = best(st, objective)
    md = _markdown(st, objective, top, drawn)
    (out / "report.md").write_text("\n".join(md) + "\n")
    _settings_csv(out / "settings.csv", st)
    seeds = {len(s.rows) for s in st.settings}
    lines = [
        f"{len(st.rows)} runs, {len(st.settings)} settings ({'/'.join(map(str, sorted(seeds)))} seeds each); "
        f"axes: {', '.join(st.axes) or 'none'}",
        f"best by {objective} ({OBJECTIVES[objective].text}): " + ("none qualifies" if top is None else st.label(top)),
    ]
    if top is not None:
        lines.append("  " + ", ".join(f"{m} {cell(top, m)}" for m in HEADLINE if m in st.metrics))
    lines.append(f"wrote {out}/report.md, settings.csv and {len(drawn)} figures")
    return lines


def _markdown(st: Study, objective: str, top: Setting | None, drawn: Sequence[str]) -> list[str]:
    shown = [m for m in HEADLINE if m in st.metrics] or list(st.metrics[:6])
    md = [f"# Sweep of {', '.join(sorted({str(r['scenario']) for r in st.rows}))}: {len(st.rows)} runs", ""]
    md.append(f"Code versions: {', '.join(sorted({str(r['code_version']) for r in st.rows}))}. Mean ± std over seeds.")
    for axis in st.axes:
        md += ["", f"## Against {axis} (the other axes at their reference)", ""]
        md += _table([axis] + shown, [[fmt(s.rows[0].get(axis))] + [cell(s, m) for m in shown] for s in st.along(axis)])
    md += ["", f"## Best by `{objective}`: {OBJECTIVES[objective].text}", ""]
    if top is None:
        md.append("No setting qualifies.")
    else:
        md += [f"**{st.label(top)}** ({len(top.rows)} seeds)", ""]
        md += _table(["metric", "mean ± std"], [[m, cell(top, m)] for m in st.metrics])
    front = pareto(objective_points(st.settings))
    md += ["", "## Pareto set: entering, coverage (max) against d_min (max) and RMS jerk (min)", ""]
    md += _table(
        ["setting"] + shown,
        [[st.label(s)] + [cell(s, m) for m in shown] for s, f in zip(st.settings, front, strict=True) if f],
    )
    md += ["", "## Figures", ""] + [f"![{name}]({name})" for name in drawn]
    return md


def _table(header: Sequence[str], body: Sequence[Sequence[str]]) -> list[str]:
    return ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)] + ["| " + " | ".join(r) + " |" for r in body]


def _settings_csv(path: Path, st: Study) -> None:
    with open(path, "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(list(st.axes) + ["seeds"] + [f"{m}_{k}" for m in st.metrics for k in ("mean", "std")])
        for s in st.settings:
            w.writerow(
                [s.rows[0].get(a) for a in st.axes]
                + [len(s.rows)]
                + [f"{x:.6g}" for m in st.metrics for x in (s.mean(m), s.std(m))]
            )
