"""Chapter 4 reproduced and extended: move-blocking MPC, every number read from the runs' logs.

Three things, each flown through the bridge into MCAP logs and measured from them:

- :func:`reproduce` - section 4.4: the pitch model (4.7) tracking 20 deg from 1 s to 7 s,
  horizon 10 at 0.1 s, Table 4.2's limits, e_th = 0.001, with fixed blocking (blocks of 3),
  moving-window blocking and the LQR-based optimal blocking (plus the unblocked MPC as the
  yardstick). Prints our rise time, settling time, overshoot, decision variables per step
  and compute time beside the dissertation's, and plots figures 4.1-4.6.
- :func:`sweep` - the chapter's open question (how to choose e_th): e_th over several decades,
  tracking error and overshoot against decision variables and compute time per step.
- :func:`sweep_relative` - a systematic e_th (its "future" of section 4.4): a fraction of the
  largest change of the offline LQR's increments, on the pitch model and both F-16 plants.
- :func:`mimo` - the chapter's future work: blocking on the two-input F-16 longitudinal MPC
  (lmpc on the "linear" plant, the ``pullup`` maneuver): compute saved and performance lost
  against the unblocked MPC.

Every run is flown by the campaign runner (:func:`harness.campaign.run_campaign`): the logs
go to ``<out>/runs/<run id>.mcap``, a rerun into the same ``--out`` flies only what is not
there yet (a fresh folder for fresh compute timings), and ``--backend local --workers N``
flies them in parallel (the default, ``inline``, flies one after another in this process, as
compute timings on a shared machine want).

Command line: ``viper blocking {reproduce,sweep,sweep-rel,mimo}`` (or
``python -m harness.studies.blocking {reproduce,...}``).
"""

from __future__ import annotations

import argparse
import json
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from aircraft.states import DEG, U, state_index
from harness.campaign.command import add_backend_options
from harness.plots import pyplot, save_figure

#: Section 4.4's reported figures: rise time s, settling time s, overshoot %, compute s (the
#: whole 10 s run in MATLAB on the author's laptop; ours is the sum of per-step solve times).
DISSERTATION = {
    "fixed": {"rise_time_s": 0.90, "settling_time_s": 2.10, "overshoot_pct": 10.0,
              "compute_s": 1.70},
    "moving": {"rise_time_s": 0.80, "settling_time_s": 1.80, "overshoot_pct": 7.5,
               "compute_s": 1.14},
    "lqr": {"rise_time_s": 0.70, "settling_time_s": 0.70, "overshoot_pct": 0.5,
            "compute_s": 1.13},
}
STRATEGY_LABEL = {"none": "unblocked", "fixed": "fixed (3)", "moving": "moving window (3)",
                  "lqr": "LQR-based"}
#: Section 4.4: sampling 0.1 s.
PITCH_PERIOD_S = 0.1


# --------------------------------------------------------------------------------------------
# One run and what its log says
# --------------------------------------------------------------------------------------------


@dataclass
class RunSummary:
    """What one run's log says, for the tables and plots."""

    label: str
    log: Path
    status: str
    t: np.ndarray  # plant time, s
    y: np.ndarray  # tracked output (rad)
    ref: np.ndarray  # its reference at plant time (rad)
    elevator: np.ndarray  # commanded elevator (rad), plant time
    metrics: dict[str, float]
    n_free: np.ndarray  # decision variables per control step
    step_time_s: np.ndarray  # controller step time per control step, timed by the bridge
    extra: dict[str, float] = field(default_factory=dict)


def fly(plant: str, maneuver: str, options: dict, out: Path, period_s: float,
        label: str = "", sensors: str = "truth") -> Path:
    """Fly one blocking-MPC run through the bridge into ``out``; returns the log path.

    Sensors default to "truth": the chapter's results are the control law's alone (full,
    exact state feedback), so no sensor noise blurs the comparison of blocking strategies.
    """
    from harness.bridge import RunConfig, run

    cfg = RunConfig(maneuver=maneuver, controller="blocking", plant=plant, sensors=sensors,
                    control_period_s=period_s, controller_options=dict(options), out=out)
    res = run(cfg)
    if res.status != "ok":
        raise RuntimeError(f"{label or out}: run aborted: {res.reason}")
    return res.log_path


def summarise(log: Path, label: str, signal: str) -> RunSummary:
    """Read a log and measure it with harness.metrics: the first step of ``signal``'s
    reference (rise 10-90 %, settling 2 %, overshoot), its RMS error over the run, limit
    violations; decision variables and compute from the /control records."""
    from harness import metrics as hm
    from harness.log import read_run

    d = read_run(log)
    rm = hm.run_metrics(d)
    sm = rm[signal]
    first = sm["steps"][0] if sm["steps"] else {}

    def num(v: float | None) -> float:
        return float("nan") if v is None else float(v)

    m = {k: num(first.get(k)) for k in ("rise_time_s", "settling_time_s", "overshoot_pct",
                                         "steady_state_error", "t_step_s")}
    m["rms_error_deg"] = num(sm["rms_error"]) / DEG
    m["limit_violations"] = float(rm["limit_violations"]["count"])
    t = d.plant["t_s"]
    tc = d.control["t_s"]
    n_free = d.control["extra"].get("n_free", np.full(len(tc), np.nan))
    step_time = d.control["controller_time_s"]  # the bridge's clock, not lmpc's own account
    m["n_free_mean"] = float(np.nanmean(n_free))
    m["n_free_min"] = float(np.nanmin(n_free))
    m["n_free_max"] = float(np.nanmax(n_free))
    m["compute_s"] = float(np.sum(step_time))
    m["step_median_ms"] = float(np.median(step_time) * 1e3)
    m["step_worst_ms"] = float(np.max(step_time) * 1e3)
    qp = d.control["wall_clock_s"].get("controller.qp")
    m["qp_median_ms"] = float(np.nanmedian(qp) * 1e3) if qp is not None else float("nan")
    it = d.control["iterations"]
    # solver iterations; NaN where the solver reports none (lmpc logs -1 for those)
    m["iters_mean"] = float(np.mean(it)) if it.size and np.all(it >= 0) else float("nan")
    # the reference each plant sample was tracking (the last control step's), for the plots
    idx = np.clip(np.searchsorted(tc, t + 1e-9, side="right") - 1, 0, len(tc) - 1)
    ref = d.control["ref"][signal][idx]
    y = d.plant["x"][:, state_index(signal)]
    return RunSummary(label, log, str(rm["outcome"]), t, y, ref,
                      d.plant["u_cmd"][:, U.ELEVATOR], m, n_free, step_time)


def solver_name(log: Path) -> str:
    """The QP solver a run used: its controller option, else lmpc's default (from the log's
    run configuration and the code of this build)."""
    from controllers.options import LmpcOptions
    from harness.log import read_metadata

    opts = read_metadata(log).get("run", {}).get("controller_options", {}) or {}
    return str(opts.get("solver", LmpcOptions().solver))


@dataclass(frozen=True)
class Case:
    """One configuration of a study: flown ``repeats`` times, measured as one row."""

    plant: str
    maneuver: str
    options: dict
    period_s: float
    signal: str
    label: str
    extra: dict = field(default_factory=dict)


def measure_all(cases: list[Case], out: Path, repeats: int = 3, backend: str = "inline",
                workers: int | None = None, name: str = "blocking") -> list[RunSummary]:
    """Fly every case ``repeats`` times through the campaign runner (one campaign, so one
    progress bar and one pool) into ``out``; one :class:`RunSummary` per case.

    Performance from the first repeat's log (the runs are deterministic: the repeats' logs
    are the same bar the clock), compute as the median over the repeats of each run's
    per-step median (worst: the worst step of all), so one run's scheduling noise on a shared
    machine does not decide a comparison. A run that aborted or could not be flown stops the
    study, naming it.
    """
    from harness.campaign import run_campaign

    runs = [{"maneuver": c.maneuver, "controller": "blocking", "plant": c.plant,
             "sensors": "truth", "control_period_s": c.period_s,
             "controller_options": dict(c.options), "repeat": k}
            for c in cases for k in range(repeats)]
    print(f"{name}: {len(cases)} configurations x {repeats} repeats = {len(runs)} runs "
          f"({backend}), logs in {out / 'runs'}", flush=True)
    res = run_campaign(runs, backend=backend, workers=workers, out=out, name=name)
    summaries = []
    for i, c in enumerate(cases):
        reps = []
        for k in range(repeats):
            row = res.rows[i * repeats + k]
            if row["status"] != "ok":
                raise RuntimeError(f"{c.label}: run aborted: {row['reason']}")
            reps.append(summarise(res.log(i * repeats + k), c.label, c.signal))
        r = reps[0]
        r.extra.update(c.extra)
        r.metrics.update(
            step_median_ms=float(np.median([x.metrics["step_median_ms"] for x in reps])),
            qp_median_ms=float(np.median([x.metrics["qp_median_ms"] for x in reps])),
            compute_s=float(np.median([x.metrics["compute_s"] for x in reps])),
            step_worst_ms=float(np.max([x.metrics["step_worst_ms"] for x in reps])),
            repeats=float(repeats))
        summaries.append(r)
    return summaries


def _iters(rows: list[RunSummary]) -> bool:
    """Whether the QP solver reported iterations (DAQP, the default, reports none): the tables
    show the column only then."""
    return any(np.isfinite(r.metrics["iters_mean"]) for r in rows)


def _iter_cell(m: dict[str, float], shown: bool) -> str:
    return f" {_f(m['iters_mean'], '.1f'):>5}" if shown else ""


# --------------------------------------------------------------------------------------------
# Section 4.4
# --------------------------------------------------------------------------------------------


def reproduce(out_dir: Path = Path("logs/blocking"), e_th: float = 1e-3,
              options: dict | None = None, plots: bool = True, repeats: int = 3,
              backend: str = "inline", workers: int | None = None) -> list[RunSummary]:
    """Fly section 4.4's three strategies (and the unblocked MPC), print, plot, return."""
    from controllers.blocking import fixed_blocking_matrix, matrix_to_blocks
    from controllers.options import AIRFRAME_DEFAULTS

    out_dir.mkdir(parents=True, exist_ok=True)
    cases = [Case("pitch", "pitch-step", {"strategy": strat, "e_th": e_th, **(options or {})},
                  PITCH_PERIOD_S, "theta", strat) for strat in ("none", "fixed", "moving", "lqr")]
    # "blocking 3 consecutive inputs" read as Table 4.1 draws it: the first move free, then
    # blocks of 3 ((1, 3, 3, 3) at N = 10)
    n = int((options or {}).get("N", AIRFRAME_DEFAULTS["pitch"]["N"]))
    lengths = [1, *matrix_to_blocks(fixed_blocking_matrix(n - 1, min(3, n - 1)))] if n > 1 else [1]
    cases.append(Case("pitch", "pitch-step", {"strategy": "fixed", "blocks": lengths,
                                              **(options or {})}, PITCH_PERIOD_S, "theta",
                      "fixed", {"variant": 1.0}))
    *rows, table41 = measure_all(cases, out_dir, repeats, backend, workers, "blocking 4.4")
    print_table([*rows, table41])
    if plots:
        for p in plot_figures(rows, out_dir):
            print(f"wrote {p}")
    return rows


def _f(v: float | None, fmt: str = ".2f") -> str:
    return "-" if v is None or v != v else format(v, fmt)


def print_table(rows: list[RunSummary]) -> None:
    print("Section 4.4, pitch model (4.7), the 20 deg step at 1 s: ours / dissertation")
    iters = _iters(rows)
    print(f"{'strategy':20} {'tr s':>11} {'ts s':>11} {'OS %':>11} {'compute s':>12} "
          f"{'vars/step':>14} {'step ms':>8} {'QP ms':>6}{' iters' if iters else ''} "
          f"{'RMS deg':>8}")
    for r in rows:
        m, ref = r.metrics, DISSERTATION.get(r.label, {})

        def both(k: str, fmt: str = ".2f", m=m, ref=ref) -> str:
            return f"{_f(m.get(k), fmt):>5} / {_f(ref.get(k), fmt):<4}"

        vars_ = f"{m['n_free_mean']:.2f} [{m['n_free_min']:.0f}-{m['n_free_max']:.0f}]"
        name = "fixed 1,3,3,3 (T4.1)" if "variant" in r.extra else STRATEGY_LABEL[r.label]
        print(f"{name:20} {both('rise_time_s')} {both('settling_time_s')} "
              f"{both('overshoot_pct', '.1f')} {both('compute_s', '.3f'):>12} {vars_:>14} "
              f"{m['step_median_ms']:8.3f} {m['qp_median_ms']:6.3f}"
              f"{_iter_cell(m, iters)} "
              f"{m['rms_error_deg']:8.3f}")
    print("tr 10-90 %, ts 2 % band, OS of the step; compute: ours = the controller's time summed "
          f"over the run's 100 steps (median of repeats; this machine, QP solver "
          f"{solver_name(rows[0].log)}), dissertation = "
          "MATLAB run time; vars/step: mean [min-max] of M_k; RMS: pitch error over the run.")


def plot_figures(rows: list[RunSummary], out_dir: Path) -> list[Path]:
    """Figures 4.1-4.3 (pitch) and 4.4-4.6 (elevator) for fixed, moving, LQR-based; PNG."""
    plt = pyplot()

    by = {r.label: r for r in rows}
    paths = []
    for n, strat in enumerate(("fixed", "moving", "lqr")):
        r = by[strat]
        for kind, fig_no in (("pitch", 1 + n), ("elevator", 4 + n)):
            fig, ax = plt.subplots(figsize=(7, 3.6))
            if kind == "pitch":
                ax.plot(r.t, r.ref / DEG, "k--", lw=1, label="reference")
                if "none" in by:
                    ax.plot(by["none"].t, by["none"].y / DEG, color="0.7", lw=1,
                            label="unblocked MPC")
                ax.plot(r.t, r.y / DEG, lw=1.6, label=STRATEGY_LABEL[strat])
                ax.axhline(20.0, color="r", lw=0.8, ls=":", label="pitch limit (Table 4.2)")
                ax.set_ylabel("pitch angle, deg")
                m = r.metrics
                ax.set_title(f"Fig. 4.{fig_no}: {STRATEGY_LABEL[strat]} blocking MPC, reference "
                             f"tracking (tr {_f(m['rise_time_s'])} s, ts "
                             f"{_f(m['settling_time_s'])} s, OS {_f(m['overshoot_pct'], '.1f')} %)",
                             fontsize=9)
            else:
                ax.plot(r.t, r.elevator / DEG, lw=1.6, label=STRATEGY_LABEL[strat])
                for s in (-15.0, 15.0):
                    ax.axhline(s, color="r", lw=0.8, ls=":")
                ax.set_ylabel("elevator, deg")
                ax.set_title(f"Fig. 4.{fig_no}: {STRATEGY_LABEL[strat]} blocking MPC, input "
                             f"(mean {r.metrics['n_free_mean']:.2f} decision variables/step)",
                             fontsize=9)
            ax.set_xlabel("time, s")
            ax.grid(alpha=0.3)
            ax.legend(fontsize=8, loc="best")
            paths.append(save_figure(fig, out_dir / f"fig4_{fig_no}_{strat}_{kind}.png"))
    return paths


# --------------------------------------------------------------------------------------------
# The e_th sweep
# --------------------------------------------------------------------------------------------

SWEEP_E_TH = (0.0, 1e-6, 1e-5, 1e-4, 3e-4, 1e-3, 3e-3, 1e-2, 3e-2, 1e-1)


def sweep(out_dir: Path = Path("logs/blocking/sweep"), e_ths: tuple[float, ...] = SWEEP_E_TH,
          options: dict | None = None, plots: bool = True, repeats: int = 3,
          backend: str = "inline", workers: int | None = None) -> list[RunSummary]:
    """Fly the pitch step with the LQR-based blocking at each e_th (rad), plus fixed and
    moving for reference; print and plot error / overshoot against variables and compute."""
    out_dir.mkdir(parents=True, exist_ok=True)
    cases = [Case("pitch", "pitch-step", {"strategy": "lqr", "e_th": e, **(options or {})},
                  PITCH_PERIOD_S, "theta", "lqr", {"e_th": e}) for e in e_ths]
    cases += [Case("pitch", "pitch-step", {"strategy": strat, **(options or {})},
                   PITCH_PERIOD_S, "theta", strat) for strat in ("fixed", "moving")]
    measured = measure_all(cases, out_dir, repeats, backend, workers, "e_th sweep")
    rows, refs = measured[:len(e_ths)], measured[len(e_ths):]
    iters = _iters(measured)
    print("e_th sweep, LQR-based blocking on the pitch step (e_th in rad of elevator), QP "
          f"solver {solver_name(rows[0].log)}")
    print(f"{'e_th':>8} {'vars/step':>9} {'step ms':>8} {'QP ms':>7}{' iters' if iters else ''} "
          f"{'RMS err deg':>11} {'OS %':>6} {'tr s':>5} {'ts s':>5}")
    for r in [*rows, *refs]:
        m = r.metrics
        name = f"{r.extra['e_th']:8.0e}" if "e_th" in r.extra else f"{r.label:>8}"
        print(f"{name} {m['n_free_mean']:9.2f} {m['step_median_ms']:8.3f} "
              f"{m['qp_median_ms']:7.3f}{_iter_cell(m, iters)} "
              f"{m['rms_error_deg']:11.3f} {_f(m['overshoot_pct'], '6.2f')} "
              f"{_f(m['rise_time_s'], '5.2f')} {_f(m['settling_time_s'], '5.2f')}")
    if plots:
        print(f"wrote {plot_sweep(rows, refs, out_dir)}")
    return rows + refs


def plot_sweep(rows: list[RunSummary], refs: list[RunSummary], out_dir: Path) -> Path:
    plt = pyplot()

    fig, axes = plt.subplots(3, 3, figsize=(14, 10))
    # DAQP, the default solver, reports no iterations: the middle column is the whole
    # controller step as the bridge timed it (the QP and the blocking around it)
    xs = (("n_free_mean", "decision variables per step (mean)"),
          ("step_median_ms", "controller step time, median of repeats (ms)"),
          ("qp_median_ms", "QP time per step, median of repeats (ms)"))
    ys = (("rms_error_deg", "RMS pitch tracking error (deg)"), ("overshoot_pct", "overshoot (%)"),
          ("settling_time_s", "settling time, 2 % (s)"))
    for i, (yk, yl) in enumerate(ys):
        for j, (xk, xl) in enumerate(xs):
            ax = axes[i, j]
            x = [r.metrics[xk] for r in rows]
            y = [np.nan if r.metrics[yk] is None else r.metrics[yk] for r in rows]
            # joined in e_th order where that is monotone (variables), dots elsewhere
            ax.plot(x, y, "o-" if j == 0 else "o", label="LQR-based, e_th sweep")
            for r, xv, yv in zip(rows, x, y, strict=True):
                ax.annotate(f"{r.extra['e_th']:.0e}", (xv, yv), fontsize=7,
                            textcoords="offset points", xytext=(3, 3))
            for r, mk in zip(refs, ("s", "^"), strict=True):
                ax.plot(r.metrics[xk], r.metrics[yk], mk, ms=8, label=STRATEGY_LABEL[r.label])
            ax.set_xlabel(xl)
            ax.set_ylabel(yl)
            ax.grid(alpha=0.3)
    axes[0, 0].legend(fontsize=8)
    return save_figure(fig, out_dir / "eth_sweep.png", "Chapter 4's open question: e_th "
                       "against performance, variables and compute (pitch model 4.7)")


#: Cases of the relative-threshold sweep: plant, maneuver, control period, tracked signal.
REL_CASES = {
    "pitch": ("pitch", "pitch-step", PITCH_PERIOD_S, "theta"),
    "linear": ("linear", "pullup", 0.02, "alpha"),
    "jsbsim": ("jsbsim", "pullup", 0.02, "alpha"),
}
SWEEP_E_TH_REL = (0.001, 0.002, 0.005, 0.01, 0.02, 0.05)


def sweep_relative(out_dir: Path = Path("logs/blocking/sweep-rel"),
                   cases: tuple[str, ...] = ("pitch", "linear", "jsbsim"),
                   rels: tuple[float, ...] = SWEEP_E_TH_REL, plots: bool = True,
                   repeats: int = 1, backend: str = "inline", workers: int | None = None
                   ) -> dict[str, list[RunSummary]]:
    """A systematic e_th: a fraction ``e_th_rel`` of the largest change of the offline LQR's
    increments, swept on the pitch model, the linear F-16 and the JSBSim F-16, each against
    its unblocked MPC. Returns case -> [unblocked, then one run per fraction]."""
    out_dir.mkdir(parents=True, exist_ok=True)
    todo = []
    for c in cases:
        plant, man, period, sig = REL_CASES[c]
        todo.append(Case(plant, man, {"strategy": "none"}, period, sig, "none"))
        todo += [Case(plant, man, {"strategy": "lqr", "e_th_rel": rel}, period, sig, "lqr",
                      {"e_th_rel": rel}) for rel in rels]
    measured = iter(measure_all(todo, out_dir, repeats, backend, workers, "e_th_rel sweep"))
    res: dict[str, list[RunSummary]] = {c: [next(measured) for _ in range(len(rels) + 1)]
                                        for c in cases}
    iters = _iters([r for rows in res.values() for r in rows])
    print("e_th as a fraction of the largest LQR change: cost against the unblocked MPC")
    print(f"{'case':7} {'e_th_rel':>8} {'e_th':>9} {'vars':>11} {'RMS / unbl.':>11} "
          f"{'ts s (unbl.)':>13} {'OS % (unbl.)':>13}{' iters' if iters else ''}")
    for c, (base, *runs) in res.items():
        for r in runs:
            r.extra["e_th"] = _logged_e_th(r.log)
            m, b = r.metrics, base.metrics
            print(f"{c:7} {r.extra['e_th_rel']:8.3f} {r.extra['e_th']:9.2e} "
                  f"{m['n_free_mean']:5.2f} / {b['n_free_mean']:<3.0f} "
                  f"{m['rms_error_deg'] / b['rms_error_deg']:11.3f} "
                  f"{_f(m['settling_time_s']):>6} ({_f(b['settling_time_s'])}) "
                  f"{_f(m['overshoot_pct'], '.1f'):>6} ({_f(b['overshoot_pct'], '.1f')})"
                  f"{_iter_cell(m, iters)}")
    if plots:
        print(f"wrote {plot_sweep_relative(res, out_dir)}")
    return res


def _logged_e_th(log: Path) -> float:
    from harness.log import read_run

    return float(np.nanmean(read_run(log).control["extra"]["e_th"]))


def plot_sweep_relative(res: dict[str, list[RunSummary]], out_dir: Path) -> Path:
    plt = pyplot()

    fig, axes = plt.subplots(1, 3, figsize=(14, 4))
    for c, rows in res.items():
        b, runs = rows[0].metrics, rows[1:]
        rel = [r.extra["e_th_rel"] for r in runs]
        axes[0].semilogx(rel, [r.metrics["n_free_mean"] / b["n_free_mean"] for r in runs], "o-",
                         label=c)
        axes[1].semilogx(rel, [r.metrics["rms_error_deg"] / b["rms_error_deg"] for r in runs],
                         "o-", label=c)
        axes[2].semilogx(rel, [r.metrics["settling_time_s"] - b["settling_time_s"]
                               for r in runs], "o-", label=c)
    for ax, yl in zip(axes, ("decision variables / unblocked", "RMS error / unblocked",
                             "settling time - unblocked (s)"), strict=True):
        ax.set_xlabel("e_th / largest LQR change")
        ax.set_ylabel(yl)
        ax.grid(alpha=0.3, which="both")
        ax.legend(fontsize=8)
    return save_figure(fig, out_dir / "eth_relative_sweep.png",
                       "A systematic e_th: a fraction of the offline LQR's largest change")


# --------------------------------------------------------------------------------------------
# MIMO: the F-16 longitudinal MPC (two inputs)
# --------------------------------------------------------------------------------------------


MIMO_E_TH = (1e-3, 3e-4, 1e-4)


def mimo(out_dir: Path = Path("logs/blocking/mimo"), plant: str = "linear",
         e_ths: tuple[float, ...] = MIMO_E_TH, period_s: float = 0.02,
         options: dict | None = None, plots: bool = True, repeats: int = 3,
         backend: str = "inline", workers: int | None = None) -> list[RunSummary]:
    """Blocking on lmpc's two-input (throttle, elevator) F-16 MPC, flying ``pullup`` on the
    ``linear`` plant (the dissertation's LTI model) or on ``jsbsim`` (lmpc's design is then
    JSBSim's linearisation at trim; the offline LQR of the blocking runs on it too).

    lmpc's own tuning and control period (0.02 s); the LQR-based blocking at each of
    ``e_ths`` (rad of elevator and fraction of throttle: at 50 Hz the LQR's second
    differences are ~25 times smaller than at section 4.4's 10 Hz, so e_th scales down).
    """
    out_dir.mkdir(parents=True, exist_ok=True)
    runs = [("none", {}), ("fixed", {}), ("moving", {})]
    runs += [("lqr", {"e_th": e}) for e in e_ths]
    cases = [Case(plant, "pullup", {"strategy": strat, **extra, **(options or {})}, period_s,
                  "alpha", strat, dict(extra)) for strat, extra in runs]  # lmpc's own tuning
    rows = measure_all(cases, out_dir, repeats, backend, workers, "blocking mimo")
    iters = _iters(rows)
    base = rows[0].metrics
    print(f"MIMO: lmpc (throttle + elevator, its own tuning) on the {plant} plant, pullup, "
          f"control period {period_s:g} s, QP solver {solver_name(rows[0].log)}")
    print(f"{'strategy':24} {'vars/step':>9} {'QP ms':>7} {'vs none':>8}"
          f"{' iters' if iters else ''} "
          f"{'tr s':>6} {'ts s':>6} {'OS %':>6} {'RMS err deg':>11} {'vs none':>8}")
    for r in rows:
        m = r.metrics
        name = STRATEGY_LABEL[r.label] + (f" {r.extra['e_th']:.0e}" if "e_th" in r.extra
                                          else "")
        print(f"{name:24} {m['n_free_mean']:9.2f} {m['qp_median_ms']:7.3f} "
              f"{m['qp_median_ms'] / base['qp_median_ms']:8.2f}"
              f"{_iter_cell(m, iters)} "
              f"{_f(m['rise_time_s'], '6.2f')} {_f(m['settling_time_s'], '6.2f')} "
              f"{_f(m['overshoot_pct'], '6.1f')} {m['rms_error_deg']:11.3f} "
              f"{m['rms_error_deg'] / base['rms_error_deg']:8.2f}")
    if plots:
        plt = pyplot()

        fig, (a1, a2) = plt.subplots(2, 1, figsize=(8, 6), sharex=True)
        a1.plot(rows[0].t, rows[0].ref / DEG, "k--", lw=1, label="reference")
        for r in rows:
            lab = STRATEGY_LABEL[r.label] + (f" e_th {r.extra['e_th']:.0e}" if "e_th" in r.extra
                                             else "")
            a1.plot(r.t, r.y / DEG, lw=1.2, label=lab)
            a2.plot(r.t, r.elevator / DEG, lw=1.2, label=lab)
        a1.set_ylabel("alpha, deg")
        a2.set_ylabel("elevator cmd, deg")
        a2.set_xlabel("time, s")
        for a in (a1, a2):
            a.grid(alpha=0.3)
            a.legend(fontsize=8)
        p = save_figure(fig, out_dir / f"mimo_{plant}_pullup.png",
                        f"Blocking on the two-input F-16 MPC ({plant} plant, pullup)")
        print(f"wrote {p}")
    return rows


# --------------------------------------------------------------------------------------------
# Command line
# --------------------------------------------------------------------------------------------


def add_subcommand(sub: argparse._SubParsersAction) -> None:
    """``viper blocking {reproduce,sweep,sweep-rel,mimo}``: append to harness.cli.SUBCOMMANDS."""
    p = sub.add_parser("blocking", help="move-blocking MPC (ch. 4): reproduce 4.4, e_th sweeps "
                       "(absolute on 4.7; relative on 4.7 and both F-16s), MIMO on the F-16")
    p.add_argument("what", choices=("reproduce", "sweep", "sweep-rel", "mimo"))
    p.add_argument("--out", type=Path, default=None, help="log/plot folder "
                   "(default logs/blocking[/sweep|/mimo])")
    p.add_argument("--e-th", type=float, default=None,
                   help="LQR blocking threshold, rad (default: 0.001 for reproduce, "
                   "0.001, 3e-4, 1e-4 for mimo; sweep has its own list)")
    p.add_argument("--repeats", type=int, default=3,
                   help="fly each run this many times; compute is the median")
    p.add_argument("--options", type=json.loads, default={},
                   help='extra controller options as JSON, e.g. \'{"r": [1.0]}\'')
    p.add_argument("--plant", default="linear", help="mimo only: linear (default) or jsbsim")
    add_backend_options(p, default="inline")
    p.add_argument("--no-plots", action="store_true")
    p.set_defaults(func=cmd_blocking)


def cmd_blocking(a: argparse.Namespace) -> int:
    if a.e_th is not None and not (a.e_th >= 0 and np.isfinite(a.e_th)):
        raise ValueError(f"--e-th {a.e_th}; allowed: a finite number >= 0 (rad)")
    if a.repeats < 1:
        raise ValueError(f"--repeats {a.repeats}; allowed: an integer >= 1")
    if not isinstance(a.options, dict):
        raise ValueError(f"--options {a.options!r}; allowed: a JSON object")
    if a.workers is not None and a.workers < 1:
        raise ValueError(f"--workers {a.workers}; allowed: an integer >= 1")
    plots, n = not a.no_plots, a.repeats
    run = {"backend": a.backend, "workers": a.workers}
    if a.what == "reproduce":
        reproduce(a.out or Path("logs/blocking"), 1e-3 if a.e_th is None else a.e_th,
                  a.options, plots, n, **run)
    elif a.what == "sweep":
        sweep(a.out or Path("logs/blocking/sweep"), options=a.options, plots=plots, repeats=n,
              **run)
    elif a.what == "sweep-rel":
        sweep_relative(a.out or Path("logs/blocking/sweep-rel"), plots=plots, repeats=n, **run)
    else:
        e_ths = MIMO_E_TH if a.e_th is None else (a.e_th,)
        mimo(a.out or Path("logs/blocking/mimo"), a.plant, e_ths, options=a.options,
             plots=plots, repeats=n, **run)
    return 0


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m harness.studies.blocking")
    add_subcommand(p.add_subparsers(dest="command", required=True))
    a = p.parse_args(["blocking", *(argv if argv is not None else __import__("sys").argv[1:])])
    return a.func(a)


if __name__ == "__main__":
    raise SystemExit(main())
