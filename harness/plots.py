"""Saving the reports' figures: one look, one place (PNG, headless Agg backend)."""

from __future__ import annotations

from pathlib import Path


def pyplot():
    """matplotlib.pyplot on the Agg backend (no display here, nor in CI); imported late, so
    commands that draw nothing never pay for matplotlib."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def save_figure(fig, path: Path, title: str | None = None, legend=None) -> Path:
    """Title, lay out, write ``fig`` to ``path`` (PNG, or PDF/SVG by suffix) and close it;
    returns ``path``. ``legend``: a figure legend placed outside the axes, kept in the file."""
    import matplotlib.pyplot as plt

    if title:
        fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    extra = {"bbox_inches": "tight", "bbox_extra_artists": [legend]} if legend else {}
    fig.savefig(path, dpi=110, **extra)
    plt.close(fig)
    return Path(path)


def axis_label(name: str) -> str:
    """``alpha (deg)``, ``throttle (0..1)``: a signal's name with the unit it is drawn in."""
    from aircraft.states import display_unit

    return f"{name} ({'0..1' if name == 'throttle' else display_unit(name) or '-'})"


def run_figure(runs, path: Path) -> Path:
    """Tracking and surfaces of one run, or of several overlaid, from their logs.

    A panel per tracked signal (truth solid, reference dashed) and per surface (actual solid,
    command dotted, the limits in force dash-dotted), in degrees; one colour per run,
    labelled by controller, fault and seed (:func:`harness.report.labels`). The legend sits
    outside the panels, so it covers no data. A run that aborted or was recovered from a
    killed one is marked in the legend and by a vertical line where its record ends.
    """
    import numpy as np
    from matplotlib.lines import Line2D

    from aircraft.states import INPUT_NAMES, STATE_NAMES, to_display
    from harness.report import labels, outcome

    runs = list(runs) if isinstance(runs, list | tuple) else [runs]
    plt = pyplot()
    tracked: list[str] = []
    for r in runs:
        tracked += [n for n in _tracked(r) if n not in tracked]
    rows = len(tracked) + len(INPUT_NAMES)
    fig, axes = plt.subplots(rows, 1, figsize=(9, 1.7 * rows), sharex=True, squeeze=False)
    axes = axes[:, 0]
    single = len(runs) == 1
    names = labels(runs)
    colours = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    for k, r in enumerate(runs):
        c = colours[k % len(colours)]
        t, tc = r.plant["t_s"], r.control["t_s"]
        for ax, name in zip(axes, tracked, strict=False):
            if name in _tracked(r):
                i = STATE_NAMES.index(name)
                ax.plot(t, to_display(name, r.plant["x"][:, i]), color=c, lw=1.2)
            if name in r.control["ref"]:
                ax.step(tc, to_display(name, np.asarray(r.control["ref"][name])), "--",
                        color="k" if single else c, lw=0.8, where="post")
        for ax, (j, name) in zip(axes[len(tracked):], enumerate(INPUT_NAMES), strict=True):
            ax.plot(t, to_display(name, r.plant["surfaces"][:, j]), color=c, lw=1.2)
            ax.plot(t, to_display(name, r.plant["u_cmd"][:, j]), ":", color=c, lw=0.9)
            for key in ("limits_lower", "limits_upper"):
                ax.plot(t, to_display(name, r.plant[key][:, j]), "-.",
                        color="r" if single else c, lw=0.7, alpha=0.8)
        if outcome(r)[0] != "ok" and len(t):
            for ax in axes:
                ax.axvline(float(t[-1]), color=c, lw=1.0, alpha=0.6)
    for ax, name in zip(axes, [*tracked, *INPUT_NAMES], strict=True):
        ax.set_ylabel(axis_label(name), fontsize=8)
        ax.grid(True, alpha=0.3)
    axes[-1].set_xlabel("t (s)")
    handles = [Line2D([], [], color=colours[k % len(colours)], lw=2, label=names[k])
               for k in range(len(runs))] if not single else []
    ref_c, lim_c = ("k", "r") if single else ("grey", "grey")
    handles += [Line2D([], [], color="grey" if not single else colours[0], lw=1.2,
                       label="truth / actual surface"),
                Line2D([], [], color=ref_c, ls="--", lw=0.8, label="reference"),
                Line2D([], [], color="grey" if not single else colours[0], ls=":", lw=0.9,
                       label="command"),
                Line2D([], [], color=lim_c, ls="-.", lw=0.7, label="limits in force")]
    if any(outcome(r)[0] != "ok" for r in runs):
        handles.append(Line2D([], [], color="grey", marker="|", ls="none", markersize=12,
                              label="end of an aborted or recovered record"))
    legend = fig.legend(handles=handles, loc="upper left", bbox_to_anchor=(1.0, 0.98),
                        fontsize=8, frameon=False)
    return save_figure(fig, path, _title(runs, names), legend)


def _tracked(run) -> list[str]:
    """The states a run tracked: its /control references, or for a run that ended before its
    first control step, the references of the maneuver it recorded."""
    from aircraft.states import STATE_NAMES

    refs = list(run.control["ref"]) or list(
        (run.metadata.get("maneuver") or {}).get("references") or {})
    return [n for n in refs if n in STATE_NAMES]


def _title(runs, names: list[str]) -> str:
    """What was flown; for one run its outcome if it did not complete (aborted, recovered)."""
    from harness.report import outcome

    metas = [r.metadata.get("run") or {} for r in runs]
    maneuvers = sorted({str(m.get("maneuver", "?")) for m in metas})
    plants = sorted({str(m.get("plant", "?")) for m in metas})
    if len(runs) == 1:
        m = metas[0]
        head = (f"{m.get('maneuver', '?')} with {names[0]} on {m.get('plant', '?')}, seed "
                f"{m.get('seed', '?')}")
        status, text = outcome(runs[0])
        if status != "ok":
            head += "\n" + (text if len(text) < 110 else text[:107] + "...")
        return head
    return f"{', '.join(maneuvers)} on {', '.join(plants)}: {len(runs)} runs"
