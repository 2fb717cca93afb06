"""How good the prediction models are, measured against JSBSim (``viper fidelity``).

Three measurements:

1. **Tables** (:func:`surrogates.fidelity.table_errors`): every table the surrogate replaces,
   over its whole box on four samplings (uniform, breakpoints, edges, corners), RMSE and max
   error as fractions of the table's range. Targets: RMSE <= 0.5 %, max <= 3 % on each.
2. **Logged flights** (:func:`log_errors`): the surrogate fed the logged truth states and
   surfaces of MCAP runs, its forces and moments against the table model's at the same points
   (the table model reproduces JSBSim's forces/moments to ~1e-13, tests/test_model.py, so it
   stands in for what JSBSim computed; the logs do not carry forces).
3. **Open-loop prediction** (:func:`prediction_errors`): the CasADi model (tables or surrogate)
   integrated 1 s from many states of JSBSim flights, fed the surfaces JSBSim's actuators
   actually held, against where JSBSim went.

``main(argv)`` is the command (``viper fidelity``): a report in the terminal, ``--json``, plots
with ``--plots DIR``, exit status 1 when a target is missed.
"""

from __future__ import annotations

import argparse
import json
import sys
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from aircraft import aero
from aircraft.states import DEG, S, U
from harness.plots import pyplot
from surrogates import dataset, export, fidelity

#: Surrogate open-loop prediction targets over 1 s, beyond the table model's own error (the
#: surrogate adds its coefficient error): alpha, beta (deg), Vt (ft/s), q (deg/s).
PREDICTION_TARGETS = {"alpha_deg": 0.5, "beta_deg": 0.5, "vt_fps": 2.0, "q_dps": 2.0}


# ---------------------------------------------------------------------------------------------
# Open-loop prediction against JSBSim
# ---------------------------------------------------------------------------------------------


@dataclass
class Flight:
    """A JSBSim flight: time (n+1,), states (n+1, 11), surfaces (n+1, 4) as the plant reports
    them (row k+1 = what acted over step k)."""

    t: np.ndarray
    x: np.ndarray
    surfaces: np.ndarray
    label: str


def fly_plant(conditions=((500.0, 20000.0), (700.0, 10000.0), (400.0, 5000.0),
                          (850.0, 30000.0)), t_s: float = 6.0, seed: int = 0,
              out: str | Path | None = None, progress: bool = False) -> list[Flight]:
    """Fly the JSBSim plant from trims with random multi-step inputs on all four controls.

    One campaign of open-loop runs (the ``replay`` controller, ``truth`` sensors, the bridge
    at 100 Hz): every flight is a logged run in ``out/runs`` (a temporary folder when ``out``
    is None), and a rerun into the same ``out`` flies nothing twice. A new random step every
    0.5 s, alternating in sign (doublets); the first 0.5 s at the trim: predictions starting
    there would see JSBSim's post-trim engine jump (on its first step after a trim the turbine
    sets N2 straight to the throttle's value).
    """
    import tempfile

    from aircraft.jsbsim_plant import make_plant
    from harness.bridge import RunConfig
    from harness.campaign import run_campaign

    rng = np.random.default_rng(seed)
    amp = np.array([0.15, 1.5 * DEG, 3.0 * DEG, 3.0 * DEG])
    nodes = np.arange(round(t_s / 0.5) + 1) * 0.5
    plant = make_plant(0.01)
    configs, labels = [], []
    for vt, h in conditions:
        u_trim = plant.trim(vt, h).u  # the run trims the same: the doublets are about it
        u, sign = [u_trim.copy()], 1.0
        for _ in nodes[2:]:
            sign = -sign
            uk = u_trim + amp * sign * rng.uniform(0.3, 1.0, 4)
            uk[U.THROTTLE] = np.clip(uk[U.THROTTLE], 0.0, 1.0)
            u.append(uk)
        configs.append(RunConfig(
            maneuver="hold", controller="replay", sensors="truth", vt_fps=vt, alt_ft=h,
            duration_s=float(nodes[-1]), controller_options={
                "t_s": nodes.tolist(), "u": np.array(u).tolist(), "start_s": 0.0}))
        labels.append(f"vt{vt:g}_h{h:g}")
    with tempfile.TemporaryDirectory() as tmp:
        res = run_campaign(configs, backend="inline", out=out or tmp, progress=progress,
                           name="fidelity-flights")
        flights = []
        for i, label in enumerate(labels):
            log = res.data(i)
            if log is None:
                raise RuntimeError(f"fidelity flight {label} failed: {res.rows[i].get('reason')}")
            flights.append(Flight(np.asarray(log.plant["t_s"], float),
                                  np.asarray(log.plant["x"], float),
                                  np.asarray(log.plant["surfaces"], float), label))
    return flights


def prediction_errors(model, flights: list[Flight], horizon_s: float = 1.0,
                      stride_s: float = 0.25) -> dict:
    """Integrate ``model`` (RK4 at the flight's step) ``horizon_s`` from states every
    ``stride_s`` of each flight, fed the surfaces JSBSim held; errors against JSBSim."""
    import casadi as ca

    from aircraft.model import rk4_step

    errs = []
    for fl in flights:
        dt = float(fl.t[1] - fl.t[0])
        nh = round(horizon_s / dt)
        sim = rk4_step(model, dt).mapaccum(nh)
        for k0 in range(0, len(fl.t) - nh - 1, max(1, round(stride_s / dt))):
            u = fl.surfaces[k0 + 1:k0 + nh + 1].T
            traj = np.array(sim(ca.DM(fl.x[k0]), ca.DM(u))).T  # (nh, 11)
            truth = fl.x[k0 + 1:k0 + nh + 1]
            d = traj - truth
            d[:, S.PSI] = (d[:, S.PSI] + np.pi) % (2 * np.pi) - np.pi
            errs.append(d)
    e = np.array(errs)  # (n_starts, nh, 11)
    sig = {"alpha_deg": (S.ALPHA, 1 / DEG), "beta_deg": (S.BETA, 1 / DEG),
           "vt_fps": (S.VT, 1.0), "q_dps": (S.Q, 1 / DEG), "p_dps": (S.P, 1 / DEG),
           "r_dps": (S.R, 1 / DEG), "theta_deg": (S.THETA, 1 / DEG),
           "phi_deg": (S.PHI, 1 / DEG), "h_ft": (S.H, 1.0), "pa_pct": (S.PA, 1.0)}
    out = {"n_predictions": int(e.shape[0]), "horizon_s": horizon_s}
    for name, (i, f) in sig.items():
        a = np.abs(e[:, :, i]) * f
        out[name] = {"rms_at_horizon": float(np.sqrt(np.mean(a[:, -1] ** 2))),
                     "max_at_horizon": float(a[:, -1].max()),
                     "max_over_horizon": float(a.max())}
    return out


# ---------------------------------------------------------------------------------------------
# Logged flights
# ---------------------------------------------------------------------------------------------


def log_errors(d: aero.AeroDefinition, s: export.Surrogate, log_path: str | Path,
               rp_body_ft: np.ndarray) -> dict:
    """Surrogate vs table forces/moments along a logged flight (``harness.log.read_run``)."""
    from harness.log import read_run

    plant = read_run(log_path).plant
    x = np.asarray(plant["x"], float)
    surf = np.asarray(plant["surfaces"], float)
    t = np.asarray(plant["t_s"], float)
    if len(x) == 0:
        raise ValueError(f"{log_path}: no /plant records to check the surrogate along")
    ain = export.aero_inputs(d, x, surf)
    f_tab = aero.build_aero_function(d, rp_body_ft).map(len(x))
    f_nn = aero.build_aero_function(d, rp_body_ft,
                                    export.surrogate_tables_function(d, s)).map(len(x))
    tab = [np.array(v).T for v in f_tab(ain.T)[:2]]
    nn = [np.array(v).T for v in f_nn(ain.T)[:2]]
    out = {"log": str(log_path), "n": len(x), "t_s": t}
    qs = ain[:, aero.AERO_IN.index("qbar_psf")] * d.wing_area_sqft
    # body-axis coefficient equivalents: force / (qbar S), moment / (qbar S b|c|b)
    ref = {"force_lbf": np.stack([qs, qs, qs], axis=1),
           "moment_lbfft": np.stack([qs * d.wingspan_ft, qs * d.chord_ft, qs * d.wingspan_ft],
                                    axis=1)}
    for k, name in enumerate(("force_lbf", "moment_lbfft")):
        err = nn[k] - tab[k]
        out[name] = {"rms": np.sqrt(np.mean(err**2, axis=0)).tolist(),
                     "max": np.abs(err).max(axis=0).tolist(),
                     "max_frac_of_peak": (np.abs(err).max(axis=0)
                                          / np.maximum(np.abs(tab[k]).max(axis=0), 1e-9)).tolist(),
                     "max_coefficient": (np.abs(err) / ref[name]).max(axis=0).tolist(),
                     "series": err}
    out["outside_envelope"] = _excursions(d, s, x, surf, t)
    return out


def _excursions(d: aero.AeroDefinition, s: export.Surrogate, x: np.ndarray, surf: np.ndarray,
                t: np.ndarray) -> list[dict]:
    """Where a logged flight left the surrogate's envelope: per argument, the first and last
    time and the extreme value."""
    out: dict[str, dict] = {}
    for k in range(len(x)):
        for e in export.outside_envelope(x[k], surf[k], s=s, d=d):
            r = out.setdefault(e.argument, {"argument": e.argument, "allowed": list(e.allowed),
                                            "first_t_s": float(t[k]), "extreme": e.value})
            r["last_t_s"] = float(t[k])
            if abs(e.value) > abs(r["extreme"]):
                r["extreme"] = e.value
    return list(out.values())


# ---------------------------------------------------------------------------------------------
# Plots
# ---------------------------------------------------------------------------------------------


def error_maps(d: aero.AeroDefinition, s: export.Surrogate, out_dir: Path,
               n: int = 121) -> list[Path]:
    """Error maps of the 2-D tables: |surrogate - table| / range over each table's box (one
    panel per table, one figure per pair of arguments), as PNG files in ``out_dir``."""
    plt = pyplot()
    from matplotlib.colors import LogNorm

    out_dir.mkdir(parents=True, exist_ok=True)
    env = dataset.envelope(d)
    col = {a: i for i, a in enumerate(d.table_args)}
    paths = []
    two_d = [(j, t) for j, t in enumerate(d.tables) if len(t.args) == 2]
    for pair in sorted({t.args for _, t in two_d}):
        tabs = [(j, t) for j, t in two_d if t.args == pair]
        (lo0, hi0), (lo1, hi1) = env[pair[0]], env[pair[1]]
        n0, n1 = dataset.short_name(pair[0]), dataset.short_name(pair[1])
        g0, g1 = np.linspace(lo0, hi0, n), np.linspace(lo1, hi1, n)
        m0, m1 = np.meshgrid(g0, g1, indexing="ij")
        pts = np.stack([m0.ravel(), m1.ravel()], axis=1)
        full = np.tile([0.5 * (lo + hi) for lo, hi in env.values()], (len(pts), 1))
        full[:, [col[a] for a in pair]] = pts
        vals = s.tables(full)
        fig, axes = plt.subplots(1, len(tabs), figsize=(2.8 * len(tabs) + 1.2, 3.2),
                                 squeeze=False, constrained_layout=True)
        errs = [np.abs(vals[:, j] - t.lookup_many(pts)) / max(np.ptp(t.data), 1e-12)
                for j, t in tabs]
        # one logarithmic scale for the figure, 0.01 % up to its worst error (a linear 0..3 %
        # scale left a good surrogate black); a miss shows as the contour at the target
        vmax = max(100 * max(float(e.max()) for e in errs), 0.02)
        norm = LogNorm(vmin=0.01, vmax=vmax)
        for i, (ax, (_, t), err) in enumerate(zip(axes[0], tabs, errs, strict=True)):
            e = 100 * err.reshape(n, n)
            im = ax.pcolormesh(g1 / DEG, g0 / DEG, np.maximum(e, 0.01), shading="auto",
                               norm=norm, cmap="magma")
            if e.max() > 100 * fidelity.MAX_TARGET:
                ax.contour(g1 / DEG, g0 / DEG, e, levels=[100 * fidelity.MAX_TARGET],
                           colors="cyan", linewidths=0.8)
            ax.set_title(f"{t.name}: max {100 * err.max():.2f} %", fontsize=9)
            ax.set_xlabel(f"{n1} (deg)")
            if i == 0:
                ax.set_ylabel(f"{n0} (deg)")
        fig.colorbar(im, ax=axes[0].tolist(), label="|error|, % of range")
        fig.suptitle(f"surrogate vs table over the box (target: max {100 * fidelity.MAX_TARGET:g}"
                     " % of range; missed where outlined in cyan)", fontsize=9)
        p = out_dir / f"error_map_{n0}_{n1}.png"
        fig.savefig(p, dpi=110)
        plt.close(fig)
        paths.append(p)
    return paths


def flight_error_plot(res: dict, out_dir: Path) -> Path:
    """Force and moment error of the surrogate along one logged flight."""
    plt = pyplot()

    out_dir.mkdir(parents=True, exist_ok=True)
    fig, axes = plt.subplots(2, 1, figsize=(8, 5), sharex=True)
    for ax, key, labels in ((axes[0], "force_lbf", ("X", "Y", "Z")),
                            (axes[1], "moment_lbfft", ("L", "M", "N"))):
        for k, lab in enumerate(labels):
            ax.plot(res["t_s"], res[key]["series"][:, k], label=lab)
        ax.set_ylabel(key.replace("_", " "))
        ax.legend(loc="upper right", fontsize=8)
    axes[1].set_xlabel("t (s)")
    fig.suptitle(f"surrogate - tables along {Path(res['log']).name}")
    p = out_dir / f"flight_error_{Path(res['log']).stem}.png"
    fig.savefig(p, dpi=110)
    plt.close(fig)
    return p


# ---------------------------------------------------------------------------------------------
# The report and the command
# ---------------------------------------------------------------------------------------------


def fidelity_report(artefact: str | Path = export.DEFAULT_ARTEFACT, logs: list | tuple = (),
                    seed: int = 12345, n_points: int = 20000, prediction: bool = True,
                    plots_dir: str | Path | None = None,
                    flights_dir: str | Path | None = None) -> dict:
    """Every fidelity number of a surrogate artefact, with pass/fail against the targets.
    ``flights_dir``: where the prediction check's JSBSim flights are logged (a campaign:
    rerun, it flies nothing twice); None, a temporary folder."""
    from aircraft.model import build_model, parse_mass

    d = aero.parse_aero()
    s = export.load(artefact)
    if s.card.get("tables_sha256") not in (None, dataset.tables_hash(d)):
        raise ValueError(f"{artefact} was trained on other tables than {d.xml_path} "
                         "(tables_sha256 differs); retrain with `viper surrogate train`")
    tables = fidelity.table_errors(d, s.tables, n_uniform=n_points, seed=seed)
    failures = fidelity.misses(tables)
    rep: dict = {"artefact": str(artefact), "seed": seed, "n_points": n_points,
                 "targets": {"rmse_frac": fidelity.RMSE_TARGET, "max_frac": fidelity.MAX_TARGET,
                             "prediction": PREDICTION_TARGETS},
                 "tables": tables, "worst": fidelity.worst(tables)}
    mp = parse_mass(d.xml_path)
    rp = aero.structural_to_body_ft(d.aero_rp_in, mp.cg_in)
    rep["logs"] = []
    for lp in logs:
        r = log_errors(d, s, lp, rp)
        if plots_dir:
            r["plot"] = str(flight_error_plot(r, Path(plots_dir)))
        for k in ("force_lbf", "moment_lbfft"):
            r[k].pop("series")
        r.pop("t_s")
        rep["logs"].append(r)
    if prediction:
        flights = fly_plant(t_s=4.0, out=flights_dir, progress=True)
        m_nn = build_model(tables_fn=export.surrogate_tables_function(d, s))
        m_tab = build_model()
        rep["prediction_tables"] = prediction_errors(m_tab, flights)
        rep["prediction_surrogate"] = prediction_errors(m_nn, flights)
        for k, lim in PREDICTION_TARGETS.items():
            v = rep["prediction_surrogate"][k]["max_over_horizon"]
            if v > lim:
                failures.append(f"1 s prediction {k}: max {v:.3g} > {lim}")
    if plots_dir:
        rep["plots"] = [str(p) for p in error_maps(d, s, Path(plots_dir))]
    rep["failures"] = failures
    rep["ok"] = not failures
    return rep


def _print_report(rep: dict) -> None:
    print(f"surrogate {rep['artefact']}: table errors over each table's box "
          f"({rep['n_points']} uniform points + every breakpoint, edge and corner)")
    print("\n".join(fidelity.summary_lines(rep["tables"])))
    for r in rep["logs"]:
        print(f"log {r['log']} ({r['n']} steps): max |dF| {np.round(r['force_lbf']['max'], 1)} "
              f"lbf, max |dM| {np.round(r['moment_lbfft']['max'], 0)} lbf ft; as coefficients "
              f"{np.round(r['force_lbf']['max_coefficient'], 5)}, "
              f"{np.round(r['moment_lbfft']['max_coefficient'], 5)}")
        for e in r["outside_envelope"]:
            print(f"  outside the envelope: {e['argument']} up to {e['extreme']:.4g} "
                  f"(allowed {e['allowed']}) from t = {e['first_t_s']:.2f} to "
                  f"{e['last_t_s']:.2f} s")
        if "plot" in r:
            print(f"plot {r['plot']}")
    for key in ("prediction_tables", "prediction_surrogate"):
        if key in rep:
            p = rep[key]
            print(f"{key.replace('_', ' ')} ({p['n_predictions']} x {p['horizon_s']} s, max over "
                  "horizon): " + ", ".join(f"{k} {p[k]['max_over_horizon']:.3g}"
                                           for k in PREDICTION_TARGETS))
    for p in rep.get("plots", []):
        print(f"plot {p}")
    print("OK: all targets met" if rep["ok"] else "MISSED:\n  " + "\n  ".join(rep["failures"]))


def main(argv: list[str] | None = None) -> int:
    """``viper fidelity [--artefact A] [--log LOG ...] [--json] [--plots DIR]``; exit 1 on a
    missed target."""
    ap = argparse.ArgumentParser(prog="viper fidelity",
                                 description="Surrogate and model fidelity against JSBSim",
                                 formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    ap.add_argument("--artefact", type=Path, default=export.DEFAULT_ARTEFACT,
                    help="the surrogate artefact (.npz) to check")
    ap.add_argument("--log", action="append", default=[], help="MCAP run log (repeatable)")
    ap.add_argument("--json", action="store_true", help="print the report as JSON")
    ap.add_argument("--plots", type=Path, default=None, help="write PNG plots to this folder")
    ap.add_argument("--seed", type=int, default=12345, help="seed of the uniform points")
    ap.add_argument("--points", type=int, default=20000,
                    help="uniform random points per table (the other samplings are fixed)")
    ap.add_argument("--flights", type=Path, default=Path("logs/fidelity"),
                    help="folder of the prediction check's JSBSim flights (a campaign: their "
                    "logs and results; a rerun flies nothing twice)")
    ap.add_argument("--no-prediction", action="store_true",
                    help="skip the open-loop prediction check (flies JSBSim; the slow part)")
    a = ap.parse_args(argv)
    if not a.no_prediction:
        from harness.outputs import check_folder

        check_folder(a.flights, "fidelity --flights folder")
    rep = fidelity_report(a.artefact, a.log, seed=a.seed, n_points=a.points,
                          prediction=not a.no_prediction, plots_dir=a.plots,
                          flights_dir=a.flights)
    if a.json:
        print(json.dumps(rep, indent=1, default=float))
    else:
        _print_report(rep)
    return 0 if rep["ok"] else 1


if __name__ == "__main__":
    sys.exit(main())
