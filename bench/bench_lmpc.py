"""Linear MPC step time on the 7-state F-16 model: ours (OSQP) against a slow plain baseline.

For each control horizon N in (10, 20, 40, 80) and prediction horizon P = N and P = 2N (steps
of 0.02 s; the reproduction flies P = 40, N = 10):

1. closed loop: the chapter-2 maneuver (alpha +60 deg at 1 s, back at 6 s, 10 s, Table 2.3
   limits) on the linear plant, the MPC built once (setup timed apart) and
   ``LinearMpc.solve`` timed at every one of the 500 control steps; the QP inputs of every
   step are recorded;
2. ours again, ``--repeats`` times on the recorded sequence (a fresh instance each time, warm
   started step to step as in the loop): the step-time median and max are over all of them;
3. baseline, on every ``--stride``-th recorded QP (same load, seconds later): the same soft-
   constrained QP assembled densely from the model *every step* (augmented model, F, Phi,
   Hessian, M and gamma of (1.47)-(1.53)) and solved by CasADi's nlpsol with IPOPT, built per
   step, i.e. the way a first script does it. Its first move is compared with ours.

The ratio is baseline median / ours median, in wall time and in CPU time of the solving
thread (``time.thread_time``: on a shared, loaded machine wall time also counts the time the
thread waited for a core; CPU time does not). Targets: ours median <= 0.3 ms at H = 20 and a
ratio >= 10. Both sides are single-threaded; the machine is shared, so read the ratios, which
were measured seconds apart under the same load, rather than the absolute numbers.

    PYTHONPATH=. python bench/bench_lmpc.py [--repeats 3] [--stride 10]

Results (numbers, the command, versions) go to bench/results/lmpc.{json,md} (git-ignored).
"""

from __future__ import annotations

import argparse
import json
import platform
import sys
import time
from datetime import UTC, datetime
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parent.parent
if str(REPO) not in sys.path:
    sys.path.insert(0, str(REPO))

from aircraft import linear_models as lm  # noqa: E402
from aircraft.linear_plant import LinearPlant  # noqa: E402
from aircraft.plant import SurfaceLimits, Wind  # noqa: E402
from aircraft.states import DEG, S  # noqa: E402
from controllers.designs import LinearDesign  # noqa: E402
from controllers.qp import (  # noqa: E402
    SOLVERS,
    LinearMpc,
    MpcLimits,
    augment,
    prediction_matrices,
)
from core.interfaces import ControlInput  # noqa: E402

TS = 0.02
Q = np.array([1.0, 0.0, 0.0])
R = np.array([1.0, 1.0])
SLACK = (1.0, 100.0)


def closed_loop(H: int, P: int | None = None, solver: str = "daqp"
                ) -> tuple[list, np.ndarray, float, dict]:
    """The chapter-2 run at control horizon H, prediction horizon P (default H): recorded QP
    inputs, per-step solve times, setup time."""
    P = H if P is None else P
    plant = LinearPlant(dt_s=0.01)
    trim = plant.trim(500.0, 15000.0)
    st = plant.reset(trim, Wind(), 0)
    design = LinearDesign(trim)
    Ad, Bd = lm.discretize(design.A, design.B, TS)
    t0 = time.perf_counter()
    mpc = LinearMpc(Ad, Bd, design.C, P, H, Q, R, soft_outputs=(0,), slack_weights=SLACK,
                    solver=solver)
    mpc.solve(np.zeros(mpc.na), np.zeros(3), np.zeros(2), design.limits_from(SurfaceLimits(), TS))
    setup = time.perf_counter() - t0
    mpc = LinearMpc(Ad, Bd, design.C, P, H, Q, R, soft_outputs=(0,), slack_weights=SLACK,
                    solver=solver)
    rec, times, status = [], [], {}
    u = trim.u.copy()
    z_prev = None
    lim = design.limits_from(SurfaceLimits(), TS)
    for k in range(500):
        t = k * TS
        ref = trim.x[S.ALPHA] + (60 * DEG if 1.0 <= t < 6.0 else 0.0)
        inp = ControlInput(t, st.x, st.surfaces, {"alpha": ref}, u.copy())
        z = design.model_state(inp, design.measured_actuators(st.surfaces))
        z_prev = z if z_prev is None else z_prev
        x_a = np.concatenate([z - z_prev, design.C @ z])
        z_prev = z
        Rt = np.zeros((P, 3))
        Rt[:, 0] = design.output_ref("alpha", ref)
        u_prev = design.to_design_input(u)
        rec.append((x_a, Rt, u_prev))
        sol = mpc.solve(x_a, Rt, u_prev, lim)
        times.append(sol.solve_time_s)
        status[sol.status] = status.get(sol.status, 0) + 1
        u = design.to_project_input(sol.u0, trim.u)
        for _ in range(2):
            st = plant.step(u, SurfaceLimits())
    return rec, np.array(times), setup, {"lim": lim, "design": design, "Ad": Ad, "Bd": Bd,
                                          "status": status, "P": P}


def ours_on(rec: list, ctx: dict, H: int, solver: str = "daqp"
            ) -> tuple[np.ndarray, np.ndarray, list[np.ndarray]]:
    """Wall and CPU (this thread) time of every solve of the recorded sequence, first moves."""
    mpc = LinearMpc(ctx["Ad"], ctx["Bd"], ctx["design"].C, ctx["P"], H, Q, R,
                    soft_outputs=(0,), slack_weights=SLACK, solver=solver)
    wall, cpu, u0 = [], [], []
    for x_a, Rt, u_prev in rec:
        c0, w0 = time.thread_time(), time.perf_counter()
        sol = mpc.solve(x_a, Rt, u_prev, ctx["lim"])
        wall.append(time.perf_counter() - w0)
        cpu.append(time.thread_time() - c0)
        u0.append(sol.u0)
    return np.array(wall), np.array(cpu), u0


def baseline_solve(Ad, Bd, C, H, P, x_a, Rt, u_prev, lim: MpcLimits
                   ) -> tuple[np.ndarray, float, float]:
    """Dense re-assembly of the whole soft-constrained QP, then CasADi nlpsol IPOPT."""
    import casadi as ca

    c0, t0 = time.thread_time(), time.perf_counter()
    m, p = Bd.shape[1], C.shape[0]
    Aa, Ba, Ca = augment(Ad, Bd, C)
    F, Phi, _, _ = prediction_matrices(Aa, Ba, Ca, P, H)
    Qb = np.kron(np.eye(P), np.diag(Q))
    Rb = np.kron(np.eye(H), np.diag(R))
    Hs = Phi.T @ Qb @ Phi + Rb
    g = Phi.T @ Qb @ (F @ x_a - Rt.reshape(-1))
    C2 = np.kron(np.tril(np.ones((H, H))), np.eye(m))
    rows = np.arange(P) * p  # alpha rows of Y
    Phia, Fa = Phi[rows], F[rows] @ x_a
    nv = H * m
    x = ca.MX.sym("x", nv + 2)  # dU, an upper and a lower slack
    du, su, sl = x[:nv], x[nv], x[nv + 1]
    f = 0.5 * ca.dot(du, ca.mtimes(ca.DM(Hs), du)) + ca.dot(ca.DM(g), du) \
        + 0.5 * SLACK[0] * (su**2 + sl**2) + SLACK[1] * (su + sl)
    cons = ca.vertcat(ca.mtimes(ca.DM(C2), du), du, ca.mtimes(ca.DM(Phia), du) - su + sl, su, sl)
    lbg = np.concatenate([np.tile(lim.u_min - u_prev, H), np.tile(lim.du_min, H),
                          lim.y_min[0] - Fa, [0.0, 0.0]])
    ubg = np.concatenate([np.tile(lim.u_max - u_prev, H), np.tile(lim.du_max, H),
                          lim.y_max[0] - Fa, [np.inf, np.inf]])
    solver = ca.nlpsol("s", "ipopt", {"x": x, "f": f, "g": cons},
                       {"print_time": False, "ipopt": {"print_level": 0, "sb": "yes",
                                                        "tol": 1e-8}})
    sol = solver(x0=np.zeros(nv + 2), lbg=lbg, ubg=ubg)
    z = np.asarray(sol["x"]).ravel()
    return u_prev + z[:m], time.perf_counter() - t0, time.thread_time() - c0


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--horizons", type=int, nargs="+", default=[10, 20, 40, 80])
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--stride", type=int, default=10)
    ap.add_argument("--solvers", nargs="+", default=["daqp", "osqp"], choices=SOLVERS,
                    help="QP solvers timed side by side; the first is 'ours' (default: daqp "
                         "osqp)")
    ap.add_argument("--p-factors", type=int, nargs="+", default=[1, 2],
                    help="prediction horizon P = factor x control horizon N (default: 1 and 2)")
    a = ap.parse_args(argv)
    rows = []
    for H, fac in [(h, f) for f in a.p_factors for h in a.horizons]:
        print(f"N = {H}, P = {fac * H}: closed loop ...", flush=True)
        rec, t_loop, setup, ctx = closed_loop(H, fac * H, a.solvers[0])
        # every solver on the same recorded QPs, repeats interleaved (the same load for each)
        runs: dict[str, dict[str, list]] = {sv: {"w": [], "c": [], "u0": []} for sv in a.solvers}
        for i in range(a.repeats):
            for sv in a.solvers:
                print(f"N = {H}: {sv}, repeat {i + 1}/{a.repeats} ...", flush=True)
                w, c, u0 = ours_on(rec, ctx, H, sv)
                runs[sv]["w"].append(w)
                runs[sv]["c"].append(c)
                runs[sv]["u0"] = u0
        ours, ours_cpu, u0 = runs[a.solvers[0]]["w"], runs[a.solvers[0]]["c"], \
            runs[a.solvers[0]]["u0"]
        ours_all, cpu_all = np.concatenate(ours), np.concatenate(ours_cpu)
        per_solver = {sv: {"median_ms": float(np.median(np.concatenate(r["w"])) * 1e3),
                           "max_ms": float(np.concatenate(r["w"]).max() * 1e3),
                           "cpu_median_ms": float(np.median(np.concatenate(r["c"])) * 1e3),
                           "first_move_vs_default": float(np.abs(np.array(r["u0"])
                                                                 - np.array(u0)).max())}
                      for sv, r in runs.items()}
        idx = list(range(0, len(rec), a.stride))
        print(f"N = {H}: baseline on {len(idx)} QPs ...", flush=True)
        tb, cb, diff = [], [], []
        for n, i in enumerate(idx):
            x_a, Rt, u_prev = rec[i]
            ub, dt, dc = baseline_solve(ctx["Ad"], ctx["Bd"], ctx["design"].C, H, fac * H,
                                        x_a, Rt, u_prev, ctx["lim"])
            tb.append(dt)
            cb.append(dc)
            diff.append(np.abs(ub - u0[i]).max())
            if n % 10 == 9:
                print(f"   {n + 1}/{len(idx)}", flush=True)
        tb, cb = np.array(tb), np.array(cb)
        ours_sub = np.concatenate([o[idx] for o in ours])
        cpu_sub = np.concatenate([o[idx] for o in ours_cpu])
        row = {
            "N": H, "P": fac * H, "decision_variables": 2 * H + 2, "setup_ms": setup * 1e3,
            "closed_loop_median_ms": float(np.median(t_loop) * 1e3),
            "ours_median_ms": float(np.median(ours_all) * 1e3),
            "ours_p95_ms": float(np.percentile(ours_all, 95) * 1e3),
            "ours_max_ms": float(ours_all.max() * 1e3),
            "ours_cpu_median_ms": float(np.median(cpu_all) * 1e3),
            "ours_cpu_max_ms": float(cpu_all.max() * 1e3),
            "baseline_median_ms": float(np.median(tb) * 1e3),
            "baseline_max_ms": float(tb.max() * 1e3),
            "baseline_cpu_median_ms": float(np.median(cb) * 1e3),
            "ratio_median": float(np.median(tb) / np.median(ours_sub)),
            "ratio_cpu_median": float(np.median(cb) / np.median(cpu_sub)),
            "ratio_worst": float(tb.max() / ours_sub.max()),
            "max_first_move_difference": float(max(diff)),
            "status": ctx["status"],
            "solver": a.solvers[0], "solvers": per_solver,
            "load_avg_1min": __import__("os").getloadavg()[0],
        }
        rows.append(row)
        print(f"N = {H:3d}, P = {fac * H:3d}: ours median {row['ours_median_ms']:.3f} ms (CPU "
              f"{row['ours_cpu_median_ms']:.3f}), max {row['ours_max_ms']:.2f} ms | baseline "
              f"median {row['baseline_median_ms']:.1f} ms, max {row['baseline_max_ms']:.1f} ms |"
              f" ratio {row['ratio_median']:.0f}x (CPU {row['ratio_cpu_median']:.0f}x, worst vs "
              f"worst {row['ratio_worst']:.0f}x) | first moves agree to "
              f"{row['max_first_move_difference']:.1e} (deg, klb) | load "
              f"{row['load_avg_1min']:.1f}",
              flush=True)
        for sv, d in per_solver.items():
            print(f"           {sv:8s}: median {d['median_ms']:.3f} ms (CPU "
                  f"{d['cpu_median_ms']:.3f}), max {d['max_ms']:.2f} ms, first moves differ from "
                  f"{a.solvers[0]}'s by {d['first_move_vs_default']:.1e}", flush=True)
    out = REPO / "bench" / "results"
    out.mkdir(parents=True, exist_ok=True)
    import casadi
    import osqp

    meta = {"command": "PYTHONPATH=. python bench/bench_lmpc.py "
            + " ".join(argv if argv is not None else sys.argv[1:]),
            "when": datetime.now(UTC).isoformat(timespec="seconds"),
            "python": platform.python_version(), "osqp": osqp.__version__,
            "casadi": casadi.__version__, "machine": platform.machine(),
            "cpus": __import__("os").cpu_count()}
    (out / "lmpc.json").write_text(json.dumps({"meta": meta, "rows": rows}, indent=2))
    md = ["# bench_lmpc", "", f"`{meta['command']}` ({meta['when']})", "",
          "| N | P | vars | ours median ms (CPU) | ours max ms | baseline median ms | "
          "ratio (CPU) | first-move diff | load |", "|---|---|---|---|---|---|---|---|---|"]
    md += [f"| {r['N']} | {r['P']} | {r['decision_variables']} | {r['ours_median_ms']:.3f} "
           f"({r['ours_cpu_median_ms']:.3f}) | {r['ours_max_ms']:.2f} | "
           f"{r['baseline_median_ms']:.1f} | {r['ratio_median']:.0f}x "
           f"({r['ratio_cpu_median']:.0f}x) | {r['max_first_move_difference']:.1e} | "
           f"{r['load_avg_1min']:.1f} |" for r in rows]
    md += ["", "| N | P | " + " | ".join(f"{sv} median / max ms" for sv in a.solvers) + " |",
           "|---|---|" + "---|" * len(a.solvers)]
    md += [f"| {r['N']} | {r['P']} | " + " | ".join(
        f"{r['solvers'][sv]['median_ms']:.3f} / {r['solvers'][sv]['max_ms']:.2f}"
        for sv in a.solvers) + " |" for r in rows]
    (out / "lmpc.md").write_text("\n".join(md) + "\n")
    print(f"wrote {out / 'lmpc.json'} and {out / 'lmpc.md'}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
